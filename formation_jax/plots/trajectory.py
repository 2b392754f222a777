"""Trajectory figures with matplotlib (the Agg backend when no display is set)."""

from __future__ import annotations

import os

import jax
import numpy as np

from .._io.atomic import atomic_open
from .._math.quaternion import quat_to_euler
from .._programs import cached_program
from . import _draw

FIG_TRANSLATION = "relative_position_velocity.png"
FIG_ROTATION = "relative_attitude_angular_velocity.png"
FIG_FLIGHT = "flight_software.png"


# roll-pitch-yaw as one jitted program (op by op, every operation would be compiled on its own)
_euler = cached_program(jax.jit(quat_to_euler), "plots.euler")


def save_figure(fig, path: str | os.PathLike) -> None:
    """``fig.savefig(path)`` as a PNG at 120 dpi, written atomically (:mod:`formation_jax._io.atomic`)."""
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=_draw.DPI)


def translation_figure(traj, title: str | None = None, target_position=None) -> tuple[str, dict]:
    """What :func:`plot_relative_translation` draws, as a figure kind and its arrays (:mod:`._draw`)."""
    return "translation", {"t": np.asarray(traj.t), "p": np.asarray(traj.p), "v": np.asarray(traj.v),
                           "title": title,
                           "target_position": None if target_position is None else np.asarray(target_position)}


def rotation_figure(traj, title: str | None = None, target_attitude=None) -> tuple[str, dict]:
    """What :func:`plot_relative_rotation` draws, as a figure kind and its arrays (:mod:`._draw`)."""
    euler = np.degrees(np.unwrap(np.asarray(_euler(traj.q)), axis=0))
    return "rotation", {"t": np.asarray(traj.t), "q": _draw.sign_continuous(np.asarray(traj.q)),
                        "euler_deg": euler, "w": np.asarray(traj.w), "title": title,
                        "target_attitude": None if target_attitude is None else np.asarray(target_attitude)}


def plot_relative_translation(traj, title: str | None = None, fig=None, target_position=None):
    """Relative position p and velocity (LVLH) of every follower versus time (seed 002 Fig. 3).

    ``target_position`` (3,), e.g. a controller's $p_d$, is drawn as dashed lines."""
    _, kwargs = translation_figure(traj, title, target_position)
    return _draw.translation(**kwargs, fig=fig)


def plot_relative_rotation(traj, title: str | None = None, fig=None, target_attitude=None):
    """Relative attitude q_{lb,fb} (quaternion and roll-pitch-yaw) and omega^{fb}_{lb,fb} (seed 002 Fig. 4).

    ``target_attitude`` (4,), e.g. a controller's $q_d$, is drawn as dashed lines (with eta >= 0)."""
    _, kwargs = rotation_figure(traj, title, target_attitude)
    return _draw.rotation(**kwargs, fig=fig)


def trajectory_figures(traj, directory: str | os.PathLike = ".", title: str | None = None,
                       target_position=None, target_attitude=None) -> list[tuple[str, dict, str]]:
    """The two trajectory figures as (kind, arrays, path) in ``directory``: for a figure process, or
    :func:`write_figures`."""
    d = os.fspath(directory)
    return [(*translation_figure(traj, title, target_position), os.path.join(d, FIG_TRANSLATION)),
            (*rotation_figure(traj, title, target_attitude), os.path.join(d, FIG_ROTATION))]


def flight_figure(traj, latency_s: float = 0.0, title: str | None = None) -> tuple[str, dict]:
    """The flight software's figure (firing timeline, propellant and delta-v, wheel speeds) as a figure kind and its
    arrays (:func:`formation_jax.plots._draw.flight`); the trajectory needs control ticks, ``latency_s`` the
    scenario's ``[control] latency_s`` (a window starts that long after its tick)."""
    t_tick = np.asarray(traj.tick_t_s)
    return "flight", {"t_tick": t_tick, "window": t_tick + latency_s, "on_time": np.asarray(traj.thrust_on_time_s),
                      "t": np.asarray(traj.t), "mass": np.asarray(traj.mass_kg),
                      "delta_v": np.asarray(traj.delta_v_m_s), "wheel_speed": np.asarray(traj.wheel_speed_rad_s),
                      "title": title}


def write_png(path: str | os.PathLike, png: bytes) -> None:
    """Write a figure's PNG bytes to ``path`` atomically, its folder made if needed."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_open(path, "wb") as fh:
        fh.write(png)


def write_figures(figures: list[tuple[str, dict, str]]) -> list[str]:
    """Draw each (kind, arrays, path) in this process and write it atomically; returns the paths."""
    for kind, kwargs, path in figures:
        write_png(path, _draw.render(kind, kwargs))
    return [path for _, _, path in figures]


def save_trajectory_figures(traj, directory: str | os.PathLike = ".", title: str | None = None,
                            target_position=None, target_attitude=None) -> list[str]:
    """Write both figures as PNG into ``directory``; returns their paths. Targets (dashed) are optional."""
    return write_figures(trajectory_figures(traj, directory, title, target_position, target_attitude))
