"""Monte Carlo figures: dispersion envelopes over time and the final-position scatter in LVLH."""

from __future__ import annotations

import os

import numpy as np

from . import _draw
from .trajectory import write_figures

FIG_ENVELOPES = "montecarlo_dispersion.png"
FIG_SCATTER = "montecarlo_final_positions.png"


def envelopes_figure(result, title: str | None = None) -> tuple[str, dict]:
    """What :func:`plot_dispersion_envelopes` draws, as a figure kind and its arrays (:mod:`._draw`)."""
    stats = {s: np.asarray(getattr(result, f"position_error_{s}_m")) for s in ("p5", "p50", "p95", "mean")}
    return "envelopes", {"t": np.asarray(result.t), **stats, "solved": int(np.sum(result.status == 0)),
                         "title": title}


def scatter_figure(result, title: str | None = None) -> tuple[str, dict]:
    """What :func:`plot_final_scatter` draws, as a figure kind and its arrays (:mod:`._draw`)."""
    ok = np.asarray(result.status) == 0
    p_nom = np.asarray(result.nominal_position_m)[-1]
    return "scatter", {"dp": np.asarray(result.final_position_m)[ok] - p_nom, "p_nominal": p_nom,
                       "t_final": float(np.asarray(result.t)[-1]), "title": title}


def plot_dispersion_envelopes(result, title: str | None = None):
    """Position error from the nominal trajectory, $|p - p_{nominal}|$, over time, one panel per follower:
    the 5-95 % band of the solved samples, their median and mean (log scale)."""
    return _draw.envelopes(**envelopes_figure(result, title)[1])


def plot_final_scatter(result, title: str | None = None):
    """Final relative positions of the solved samples in LVLH (three projections), as offsets from the nominal
    final position (the cross at the origin; its value is in the title)."""
    return _draw.scatter(**scatter_figure(result, title)[1])


def montecarlo_figures(result, directory: str | os.PathLike = ".", title: str | None = None,
                       kinds: tuple[str, ...] = ("envelopes", "scatter")) -> list[tuple[str, dict, str]]:
    """The Monte Carlo figures ``kinds`` as (kind, arrays, path) in ``directory``
    (:func:`.trajectory.trajectory_figures`). The scatter needs of ``result`` only ``t``, ``nominal_position_m``,
    ``final_position_m`` and ``status``: the montecarlo command sends it before the statistics exist."""
    d = os.fspath(directory)
    figures = {"envelopes": (envelopes_figure, FIG_ENVELOPES), "scatter": (scatter_figure, FIG_SCATTER)}
    return [(*figures[k][0](result, title), os.path.join(d, figures[k][1])) for k in kinds]


def save_montecarlo_figures(result, directory: str | os.PathLike = ".", title: str | None = None) -> list[str]:
    """Write both Monte Carlo figures as PNG into ``directory``; returns their paths."""
    return write_figures(montecarlo_figures(result, directory, title))
