"""Relative orbital elements over a trajectory: the relative e and i vectors and the passive-safety margin."""

from __future__ import annotations

import jax
import numpy as np

from .._orbit.roe import passive_safety_margin, roe
from .._programs import cached_program
from .trajectory import _pyplot, _time_axis

_margin = cached_program(jax.jit(passive_safety_margin), "plots.margin")  # one program, not one per operation


def _vector_panel(ax, xy, names, xlabel, ylabel, title):
    """One square panel: each follower's 2-vector over time, the start (circle) and the end (square) marked."""
    for j in range(xy.shape[1]):
        line, = ax.plot(xy[:, j, 0], xy[:, j, 1], label=names[j])
        ax.plot(xy[0, j, 0], xy[0, j, 1], "o", color=line.get_color(), ms=5)
        ax.plot(xy[-1, j, 0], xy[-1, j, 1], "s", color=line.get_color(), ms=5)
    ax.plot([], [], "ko", ms=5, label="start")
    ax.plot([], [], "ks", ms=5, label="end")
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.axvline(0.0, color="0.6", lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_box_aspect(1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)


def plot_roe(scenario, traj, title: str | None = None):
    r"""The ROE of every follower over a trajectory (:func:`formation_jax.roe`), as a matplotlib Figure.

    Three panels: the relative eccentricity vector $(a\delta e_x, a\delta e_y)$ and the relative inclination
    vector $(a\delta i_x, a\delta i_y)$, each in a square panel with the start (circle) and end (square) marked,
    and the passive-safety margin (:func:`formation_jax._orbit.roe.passive_safety_margin`, the minimum
    radial-normal separation of the linear model) over time. Parallel e and i vectors keep the follower off the
    along-track axis (D'Amico & Montenbruck 2006).

    Args:
        scenario: the scenario simulated.
        traj: its trajectory (``fj.simulate(scenario)``).
        title: the figure's title.

    Returns:
        The ``matplotlib.figure.Figure`` (axes: e vector, i vector, margin).
    """
    plt = _pyplot()
    d = np.asarray(roe(scenario, traj))
    margin = np.asarray(_margin(d))
    t, tlabel = _time_axis(traj.t)
    names = [f"follower {j}" for j in range(d.shape[1])]
    fig = plt.figure(figsize=(13, 4.6))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.0, 1.0, 1.4))
    ax_e, ax_i, ax_m = (fig.add_subplot(grid[0, k]) for k in range(3))
    _vector_panel(ax_e, d[..., 2:4], names, "a dex [m]", "a dey [m]", "relative eccentricity vector")
    _vector_panel(ax_i, d[..., 4:6], names, "a dix [m]", "a diy [m]", "relative inclination vector")
    for j in range(d.shape[1]):
        ax_m.plot(t, margin[:, j], label=names[j])
    ax_m.set_xlabel(tlabel)
    ax_m.set_ylabel("min radial-normal separation [m]")
    ax_m.set_title("passive-safety margin (linear model)")
    ax_m.set_ylim(bottom=0.0)
    ax_m.grid(True, alpha=0.3)
    ax_e.legend(fontsize="small")
    fig.suptitle(title or "Relative orbital elements of the follower(s)")
    fig.tight_layout()
    return fig


FIG_ROE = "relative_orbital_elements.png"
"""The file name :func:`save_roe_figure` (and ``formation-jax simulate``) writes."""


def save_roe_figure(scenario, traj, directory=".", title: str | None = None) -> str:
    """Write :func:`plot_roe` as ``relative_orbital_elements.png`` into ``directory``; returns its path."""
    import os

    from .trajectory import save_figure

    plt = _pyplot()
    os.makedirs(directory, exist_ok=True)
    fig = plot_roe(scenario, traj, title=title)
    path = os.path.join(os.fspath(directory), FIG_ROE)
    save_figure(fig, path)
    plt.close(fig)
    return path
