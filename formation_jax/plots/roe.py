"""Relative orbital elements over a trajectory: the relative e and i vectors and the passive-safety margin."""

from __future__ import annotations

import os

import jax
import numpy as np

from .._orbit.roe import passive_safety_margin, roe
from .._programs import cached_program
from . import _draw
from .trajectory import write_figures

_margin = cached_program(jax.jit(passive_safety_margin), "plots.margin")  # one program, not one per operation

FIG_ROE = "relative_orbital_elements.png"
"""The file name :func:`save_roe_figure` (and ``formation-jax simulate``) writes."""


def roe_figure(scenario, traj, title: str | None = None) -> tuple[str, dict]:
    """What :func:`plot_roe` draws, as a figure kind and its arrays (:mod:`._draw`)."""
    d = np.asarray(roe(scenario, traj))
    return "roe", {"t": np.asarray(traj.t), "d": d, "margin": np.asarray(_margin(d)), "title": title}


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
    _, kwargs = roe_figure(scenario, traj, title)
    return _draw.roe(**kwargs)


def roe_figures(scenario, traj, directory=".", title: str | None = None) -> list[tuple[str, dict, str]]:
    """The ROE figure as (kind, arrays, path) in ``directory`` (:func:`.trajectory.trajectory_figures`)."""
    return [(*roe_figure(scenario, traj, title), os.path.join(os.fspath(directory), FIG_ROE))]


def save_roe_figure(scenario, traj, directory=".", title: str | None = None) -> str:
    """Write :func:`plot_roe` as ``relative_orbital_elements.png`` into ``directory``; returns its path."""
    return write_figures(roe_figures(scenario, traj, directory, title))[0]
