"""Trajectory figures with matplotlib (the Agg backend when no display is set)."""

from __future__ import annotations

import os

import jax
import numpy as np

from .._io.atomic import atomic_open
from .._math.quaternion import quat_to_euler
from .._programs import cached_program

FIG_TRANSLATION = "relative_position_velocity.png"
FIG_ROTATION = "relative_attitude_angular_velocity.png"


# roll-pitch-yaw as one jitted program (op by op, every operation would be compiled on its own)
_euler = cached_program(jax.jit(quat_to_euler), "plots.euler")


def _pyplot():
    # matplotlib itself falls back to Agg when there is no display; nothing to force here
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike) -> None:
    """``fig.savefig(path)`` as a PNG at 120 dpi, written atomically (:mod:`formation_jax._io.atomic`)."""
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=120)


def _time_axis(t):
    t = np.asarray(t)
    if t[-1] >= 3 * 3600:
        return t / 3600.0, "time [h]"
    if t[-1] >= 600:
        return t / 60.0, "time [min]"
    return t, "time [s]"


def _three_panels(axes_row, t, data, labels, ylabel_fmt, follower_labels):
    for i, ax in enumerate(axes_row):
        for j in range(data.shape[1]):
            ax.plot(t, data[:, j, i], label=follower_labels[j])
        ax.set_ylabel(ylabel_fmt.format(labels[i]))
        ax.grid(True, alpha=0.3)


def _sign_continuous(q):
    """q and -q are the same attitude: for display pick, sample by sample, the sign closest to the previous
    one (files keep eta >= 0)."""
    q = q.copy()
    for i in range(1, q.shape[0]):
        flip = np.sum(q[i] * q[i - 1], axis=-1) < 0.0
        q[i][flip] = -q[i][flip]
    return q


def plot_relative_translation(traj, title: str | None = None, fig=None, target_position=None):
    """Relative position p and velocity (LVLH) of every follower versus time (seed 002 Fig. 3).

    ``target_position`` (3,), e.g. a controller's $p_d$, is drawn as dashed lines."""
    plt = _pyplot()
    t, tlabel = _time_axis(traj.t)
    p, v = np.asarray(traj.p), np.asarray(traj.v)
    n = p.shape[1]
    names = [f"follower {j}" for j in range(n)]
    fig, axes = plt.subplots(3, 2, figsize=(11, 7.5), sharex=True) if fig is None else (fig, fig.axes)
    axes = np.asarray(axes).reshape(3, 2)
    _three_panels(axes[:, 0], t, p, ["x (radial)", "y (along-track)", "z (normal)"], "{} [m]", names)
    _three_panels(axes[:, 1], t, v, ["dx/dt", "dy/dt", "dz/dt"], "{} [m/s]", names)
    if target_position is not None:
        for i, ax in enumerate(axes[:, 0]):
            ax.axhline(float(np.asarray(target_position)[i]), color="k", ls="--", lw=1, label="target")
    axes[0, 0].set_title("relative position, LVLH")
    axes[0, 1].set_title("relative velocity, LVLH")
    for ax in axes[-1]:
        ax.set_xlabel(tlabel)
    if n > 1:
        axes[0, 0].legend(fontsize="small")
    fig.suptitle(title or "Relative translation of the follower(s) in the leader's LVLH frame")
    fig.tight_layout()
    return fig


def plot_relative_rotation(traj, title: str | None = None, fig=None, target_attitude=None):
    """Relative attitude q_{lb,fb} (quaternion and roll-pitch-yaw) and omega^{fb}_{lb,fb} (seed 002 Fig. 4).

    ``target_attitude`` (4,), e.g. a controller's $q_d$, is drawn as dashed lines (with eta >= 0)."""
    plt = _pyplot()
    t, tlabel = _time_axis(traj.t)
    q, w = _sign_continuous(np.asarray(traj.q)), np.asarray(traj.w)
    eul = np.degrees(np.unwrap(np.asarray(_euler(traj.q)), axis=0))
    n = q.shape[1]
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.5), sharex=True)
    comp = ["eta", "eps1", "eps2", "eps3"]
    for j in range(n):
        for i in range(4):
            axes[0].plot(t, q[:, j, i], label=f"{comp[i]}" + (f" (f{j})" if n > 1 else ""))
        for i, name in enumerate(["roll", "pitch", "yaw"]):
            axes[1].plot(t, eul[:, j, i], label=name + (f" (f{j})" if n > 1 else ""))
        for i, name in enumerate(["x", "y", "z"]):
            axes[2].plot(t, w[:, j, i], label=f"w_{name}" + (f" (f{j})" if n > 1 else ""))
    if target_attitude is not None:
        qd = np.asarray(target_attitude, dtype=float)
        if np.dot(qd, q[-1, 0]) < 0:  # the sign the display converged to
            qd = -qd
        for i in range(4):
            axes[0].axhline(qd[i], color=f"C{i}", ls="--", lw=1)
    axes[0].set_ylabel("q_{lb,fb} [-] (sign continuous)")
    axes[1].set_ylabel("roll, pitch, yaw [deg] (unwrapped)")
    axes[2].set_ylabel("omega^{fb}_{lb,fb} [rad/s]")
    axes[2].set_xlabel(tlabel)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small", ncol=4)
    axes[0].set_title("relative attitude (follower body relative to leader body) and angular velocity")
    fig.suptitle(title or "Relative rotation of the follower(s)")
    fig.tight_layout()
    return fig


def save_trajectory_figures(traj, directory: str | os.PathLike = ".", title: str | None = None,
                            target_position=None, target_attitude=None) -> list[str]:
    """Write both figures as PNG into ``directory``; returns their paths. Targets (dashed) are optional."""
    plt = _pyplot()
    os.makedirs(directory, exist_ok=True)
    paths = []
    figs = ((lambda: plot_relative_translation(traj, title=title, target_position=target_position), FIG_TRANSLATION),
            (lambda: plot_relative_rotation(traj, title=title, target_attitude=target_attitude), FIG_ROTATION))
    for make, name in figs:
        fig = make()
        path = os.path.join(os.fspath(directory), name)
        save_figure(fig, path)
        plt.close(fig)
        paths.append(path)
    return paths
