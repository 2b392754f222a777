"""Monte Carlo figures: dispersion envelopes over time and the final-position scatter in LVLH."""

from __future__ import annotations

import os

import numpy as np

from .trajectory import _pyplot, _time_axis, save_figure

FIG_ENVELOPES = "montecarlo_dispersion.png"
FIG_SCATTER = "montecarlo_final_positions.png"


def plot_dispersion_envelopes(result, title: str | None = None):
    """Position error from the nominal trajectory, $|p - p_{nominal}|$, over time, one panel per follower:
    the 5-95 % band of the solved samples, their median and mean (log scale)."""
    plt = _pyplot()
    t, tlabel = _time_axis(result.t)
    n = result.num_followers
    fig, axes = plt.subplots(n, 1, figsize=(10, 3.2 * n + 1.0), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        p5, p50, p95 = (np.asarray(getattr(result, f"position_error_{s}_m"))[:, j] for s in ("p5", "p50", "p95"))
        mean = np.asarray(result.position_error_mean_m)[:, j]
        ax.fill_between(t, p5, p95, color="C0", alpha=0.3, label="5-95 %")
        ax.plot(t, p50, color="C0", label="median")
        ax.plot(t, mean, color="C1", ls="--", label="mean")
        if np.any(p95 > 0):
            ax.set_yscale("log")
        ax.set_ylabel(f"follower {j}: |p - p_nominal| [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
    axes[-1, 0].set_xlabel(tlabel)
    ok = int(np.sum(result.status == 0))
    fig.suptitle(title or f"Dispersion of the relative position about the nominal trajectory ({ok} solved samples)")
    fig.tight_layout()
    return fig


def plot_final_scatter(result, title: str | None = None):
    """Final relative positions of the solved samples in LVLH (three projections), as offsets from the nominal
    final position (the cross at the origin; its value is in the title)."""
    plt = _pyplot()
    ok = result.status == 0
    p_nom = np.asarray(result.nominal_position_m)[-1]
    dp = np.asarray(result.final_position_m)[ok] - p_nom
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
    labels = ["x - x_nominal (radial) [m]", "y - y_nominal (along-track) [m]", "z - z_nominal (normal) [m]"]
    for ax, (i, k) in zip(axes, ((1, 0), (1, 2), (0, 2)), strict=True):
        for j in range(result.num_followers):
            ax.scatter(dp[:, j, i], dp[:, j, k], s=6, alpha=0.5, color=f"C{j}",
                       label=f"follower {j}" if result.num_followers > 1 else "samples")
        ax.plot(0.0, 0.0, "kx", ms=9, mew=2, label="nominal")
        ax.set_xlabel(labels[i])
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    nominal = "; ".join(f"[{', '.join(f'{x:.6g}' for x in p_nom[j])}] m" for j in range(result.num_followers))
    fig.suptitle(title or f"Final relative position in LVLH at t = {float(result.t[-1]):g} s about the nominal "
                          f"{nominal} ({int(np.sum(ok))} solved samples)")
    fig.tight_layout()
    return fig


def save_montecarlo_figures(result, directory: str | os.PathLike = ".", title: str | None = None) -> list[str]:
    """Write both Monte Carlo figures as PNG into ``directory``; returns their paths."""
    plt = _pyplot()
    os.makedirs(directory, exist_ok=True)
    paths = []
    for make, name in ((plot_dispersion_envelopes, FIG_ENVELOPES), (plot_final_scatter, FIG_SCATTER)):
        fig = make(result, title=title)
        path = os.path.join(os.fspath(directory), name)
        save_figure(fig, path)
        plt.close(fig)
        paths.append(path)
    return paths
