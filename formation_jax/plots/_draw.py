"""The figures drawn from plain numpy arrays, and the figure process that draws them beside a command.

This file imports only the standard library, numpy and matplotlib, never the package (so never JAX): the
``formation-jax`` commands run it as a script in a second process (:mod:`formation_jax.plots._process`), started
when the command starts, which imports matplotlib and draws on the second core while the command imports JAX and
solves. The package's plotting functions (:mod:`formation_jax.plots.trajectory`, ``roe``, ``montecarlo``) compute
what a figure shows (with JAX where needed) and call the builders here in their own process.

A figure is named by a *kind* (a key of :data:`BUILDERS`) and the keyword arguments of its builder, all numpy
arrays, numbers, strings or None: what :func:`render` needs, and what the figure process receives.
"""

from __future__ import annotations

import io
import os
import pickle
import struct
import sys
import textwrap

import numpy as np

DPI = 120
"""Resolution of every PNG the package writes."""


def _pyplot():
    # matplotlib itself falls back to Agg when there is no display; nothing to force here
    import matplotlib.pyplot as plt

    return plt


def _tight(fig) -> None:
    """Lay ``fig`` out once (``tight_layout``) and leave it without a layout engine: ``tight_layout`` leaves a
    placeholder engine behind, for which ``savefig`` draws the whole figure once more before drawing it to the file
    (a fifth of a figure's time), to the same pixels."""
    fig.tight_layout()
    fig.set_layout_engine(None)


MARGINS = {"translation": (1.1, 0.15, 0.58, 0.68, 0.25, 0.14), "rotation": (1.1, 0.15, 0.58, 0.68, 0.2, 0.1),
           "roe": (0.95, 0.15, 0.58, 0.68, 0.3, 0.2), "envelopes": (0.85, 0.15, 0.58, 0.55, 0.2, 0.1),
           "scatter": (0.75, 0.15, 0.58, 0.52, 0.25, 0.2), "flight": (1.0, 0.9, 0.58, 0.68, 0.2, 0.15)}
"""Each figure's usual layout: left, right, bottom and top margins [in], then matplotlib's ``wspace`` and ``hspace``
(fractions of a panel). ``tight_layout`` gives about these for the seed scenario and the tests' figures, with
room added. :func:`render` draws a figure so, checks it (:func:`_fits`) and lays it out with ``tight_layout`` only
where a text does not fit (a tick label wider than usual, say): every text still inside the figure and off the
others, as with ``tight_layout`` alone, for a tenth of its time where the usual margins fit."""


def _lay_out(fig, kind: str, tight: bool) -> None:
    """``tight_layout`` (:func:`_tight`), or with ``tight=False`` the usual margins of ``kind`` (:data:`MARGINS`),
    for a figure :func:`render` checks once drawn."""
    if tight:
        _tight(fig)
        return
    left, right, bottom, top, wspace, hspace = MARGINS[kind]
    width, height = fig.get_size_inches()
    fig.subplots_adjust(left=left / width, right=1.0 - right / width, bottom=bottom / height, top=1.0 - top / height,
                        wspace=wspace, hspace=hspace)


def _overlap(a, b):
    """Whether boxes ``a`` and ``b`` (``[..., x0, y0, x1, y1]``) share interior points, elementwise."""
    return (a[..., 0] < b[..., 2]) & (b[..., 0] < a[..., 2]) & (a[..., 1] < b[..., 3]) & (b[..., 1] < a[..., 3])


def _fits(fig) -> bool:
    """Whether every text of the drawn figure (tick labels, axis labels, offsets, titles, the suptitle) lies inside
    it, off every other panel and off the other panels' texts: what ``tight_layout`` would ensure, read from the
    draw itself (tick labels, placed and measured by it). False where it cannot tell."""
    try:
        renderer = fig.canvas.get_renderer()
        boxes, owner = [], []
        for k, ax in enumerate(fig.axes):
            texts = [ax.title, ax.xaxis.label, ax.yaxis.label, ax.xaxis.offsetText, ax.yaxis.offsetText]
            for axis in (ax.xaxis, ax.yaxis):
                lo, hi = sorted(axis.get_view_interval())
                slack = 1e-10 * max(abs(lo), abs(hi), hi - lo)
                for tick in (*axis.majorTicks, *axis.minorTicks):  # those drawn: labelled, and in the view
                    if lo - slack <= tick.get_loc() <= hi + slack:
                        texts += [tick.label1, tick.label2]
            for text in texts:
                if text.get_visible() and text.get_text():
                    boxes.append(text.get_window_extent(renderer).extents)
                    owner.append(k)
        suptitle = getattr(fig, "_suptitle", None)
        if suptitle is not None and suptitle.get_visible() and suptitle.get_text():
            boxes.append(suptitle.get_window_extent(renderer).extents)
            owner.append(-1)
        b, owner = np.asarray(boxes, dtype=float), np.asarray(owner)
        width, height = fig.bbox.width, fig.bbox.height
        if b[:, 0].min() < -0.5 or b[:, 1].min() < -0.5 or b[:, 2].max() > width + 0.5 or b[:, 3].max() > height + 0.5:
            return False
        panels = np.asarray([ax.bbox.extents for ax in fig.axes], dtype=float)
        others = owner[:, None] != np.arange(len(panels))[None, :]
        if np.any(_overlap(b[:, None], panels[None]) & others):
            return False
        return not np.any(_overlap(b[:, None], b[None]) & (owner[:, None] != owner[None, :]))
    except Exception:
        return False


def _new_figure(kind: str, followers: int = 1, dpi: float | None = None):
    """The empty figure (its axes, nothing drawn) that the builder of ``kind`` draws into, for ``followers``
    followers (only the envelopes have one panel each); ``dpi``: the figure's own resolution (default
    matplotlib's). :func:`render` makes it at :data:`DPI`, the file's, so that the layout's text extents are
    measured once, for the file."""
    plt = _pyplot()
    if kind == "translation":
        return plt.subplots(3, 2, figsize=(11, 7.5), sharex=True, dpi=dpi)[0]
    if kind == "rotation":
        return plt.subplots(3, 1, figsize=(10, 8.5), sharex=True, dpi=dpi)[0]
    if kind == "roe":
        fig = plt.figure(figsize=(13, 4.6), dpi=dpi)
        grid = fig.add_gridspec(1, 3, width_ratios=(1.0, 1.0, 1.4))
        for k in range(3):
            fig.add_subplot(grid[0, k])
        return fig
    if kind == "envelopes":
        return plt.subplots(followers, 1, figsize=(10, 3.2 * followers + 1.0), sharex=True, squeeze=False,
                            dpi=dpi)[0]
    if kind == "scatter":
        return plt.subplots(1, 3, figsize=(14, 4.6), dpi=dpi)[0]
    if kind == "flight":
        return plt.subplots(3, 1, figsize=(11, 9.0), sharex=True, dpi=dpi)[0]
    raise ValueError(f"unknown figure kind {kind!r}")


def followers_of(kind: str, kwargs: dict) -> int:
    """The number of followers a figure's arrays hold (what its empty figure depends on: :func:`_new_figure`)."""
    if kind == "scatter":
        return int(np.shape(kwargs["p_nominal"])[0])
    return int(np.shape(kwargs[{"translation": "p", "rotation": "q", "roe": "d", "envelopes": "p50",
                                "flight": "mass"}[kind]])[1])


def prepare(kind: str, followers: int):
    """The empty figure :func:`render` will draw ``kind`` into, made ahead, while a figure process waits for the
    arrays: the axes, their first ticks and the renderer, about a quarter of a figure's time, no longer in the
    time from the arrays to the file. It draws the same file as a figure made by :func:`render` itself
    (``tests/test_figure_process.py``)."""
    fig = _new_figure(kind, followers, DPI)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            axis.get_major_ticks(PREPARED_TICKS)
    fig.canvas.get_renderer()
    return fig


PREPARED_TICKS = 8
"""Major ticks made ahead per axis by :func:`prepare` (about what the figures show: more are made when drawn)."""


def time_axis(t):
    """Seconds, minutes or hours, whichever reads best for the span of ``t``: (values, axis label)."""
    t = np.asarray(t)
    if t[-1] >= 3 * 3600:
        return t / 3600.0, "time [h]"
    if t[-1] >= 600:
        return t / 60.0, "time [min]"
    return t, "time [s]"


def sign_continuous(q):
    """q and -q are the same attitude: for display pick, sample by sample, the sign closest to the previous
    one (files keep eta >= 0)."""
    q = np.array(q, copy=True)
    for i in range(1, q.shape[0]):
        flip = np.sum(q[i] * q[i - 1], axis=-1) < 0.0
        q[i][flip] = -q[i][flip]
    return q


def _three_panels(axes_row, t, data, labels, ylabel_fmt, follower_labels):
    for i, ax in enumerate(axes_row):
        for j in range(data.shape[1]):
            ax.plot(t, data[:, j, i], label=follower_labels[j])
        ax.set_ylabel(ylabel_fmt.format(labels[i]))
        ax.grid(True, alpha=0.3)


def translation(t, p, v, title=None, target_position=None, fig=None, tight=True):
    """Relative position and velocity (LVLH), (T, n, 3) each, over the times ``t`` (seed 002 Fig. 3); into the
    six axes of ``fig`` when given."""
    t, tlabel = time_axis(t)
    n = p.shape[1]
    names = [f"follower {j}" for j in range(n)]
    fig = _new_figure("translation") if fig is None else fig
    axes = np.asarray(fig.axes).reshape(3, 2)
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
    _lay_out(fig, "translation", tight)
    return fig


def rotation(t, q, euler_deg, w, title=None, target_attitude=None, fig=None, tight=True):
    """Relative attitude (quaternions (T, n, 4), sign-continuous, and roll-pitch-yaw in degrees (T, n, 3)) and
    angular velocity (T, n, 3) over the times ``t`` (seed 002 Fig. 4); into the three axes of ``fig`` when
    given."""
    t, tlabel = time_axis(t)
    n = q.shape[1]
    fig = _new_figure("rotation") if fig is None else fig
    axes = fig.axes
    comp = ["eta", "eps1", "eps2", "eps3"]
    for j in range(n):
        for i in range(4):
            axes[0].plot(t, q[:, j, i], label=f"{comp[i]}" + (f" (f{j})" if n > 1 else ""))
        for i, name in enumerate(["roll", "pitch", "yaw"]):
            axes[1].plot(t, euler_deg[:, j, i], label=name + (f" (f{j})" if n > 1 else ""))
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
    _lay_out(fig, "rotation", tight)
    return fig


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


def roe(t, d, margin, title=None, fig=None, tight=True):
    """Relative orbital elements ``d`` (T, n, 6; metres) and the passive-safety margin (T, n) over ``t``: the e
    and i vectors in square panels, the margin over time; into the three axes of ``fig`` when given."""
    t, tlabel = time_axis(t)
    names = [f"follower {j}" for j in range(d.shape[1])]
    fig = _new_figure("roe") if fig is None else fig
    ax_e, ax_i, ax_m = fig.axes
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
    _lay_out(fig, "roe", tight)
    return fig


def envelopes(t, p5, p50, p95, mean, solved, title=None, fig=None, tight=True):
    """Monte Carlo position errors over ``t``, (T, n) each: the 5-95 % band, median and mean per follower
    (log scale), of ``solved`` samples; into the n axes of ``fig`` when given."""
    t, tlabel = time_axis(t)
    n = p50.shape[1]
    fig = _new_figure("envelopes", n) if fig is None else fig
    axes = np.asarray(fig.axes).reshape(n, 1)
    for j, ax in enumerate(axes[:, 0]):
        ax.fill_between(t, p5[:, j], p95[:, j], color="C0", alpha=0.3, label="5-95 %")
        ax.plot(t, p50[:, j], color="C0", label="median")
        ax.plot(t, mean[:, j], color="C1", ls="--", label="mean")
        if np.any(p95[:, j] > 0):
            ax.set_yscale("log")
        ax.set_ylabel(f"follower {j}: |p - p_nominal| [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
    axes[-1, 0].set_xlabel(tlabel)
    fig.suptitle(title or f"Dispersion of the relative position about the nominal trajectory ({solved} solved "
                          "samples)")
    _lay_out(fig, "envelopes", tight)
    return fig


def scatter(dp, p_nominal, t_final, title=None, fig=None, tight=True):
    """Final relative positions of the solved samples as offsets ``dp`` (S, n, 3) from the nominal final
    position ``p_nominal`` (n, 3), three LVLH projections; into the three axes of ``fig`` when given."""
    n = p_nominal.shape[0]
    fig = _new_figure("scatter") if fig is None else fig
    axes = fig.axes
    labels = ["x - x_nominal (radial) [m]", "y - y_nominal (along-track) [m]", "z - z_nominal (normal) [m]"]
    for ax, (i, k) in zip(axes, ((1, 0), (1, 2), (0, 2)), strict=True):
        for j in range(n):
            # markers of a line, not a scatter collection: the same dots, drawn in half the time (65536 samples:
            # 0.27 s against 0.51 s)
            ax.plot(dp[:, j, i], dp[:, j, k], ls="none", marker="o", ms=6**0.5, mew=0, alpha=0.5, color=f"C{j}",
                    label=f"follower {j}" if n > 1 else "samples")
        ax.plot(0.0, 0.0, "kx", ms=9, mew=2, label="nominal")
        ax.set_xlabel(labels[i])
        ax.set_ylabel(labels[k])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    nominal = "; ".join(f"[{', '.join(f'{x:.6g}' for x in p_nominal[j])}] m" for j in range(n))
    default = (f"Final relative position in LVLH at t = {float(t_final):g} s about the nominal {nominal} "
               f"({dp.shape[0]} solved samples)")
    fig.suptitle(title or "\n".join(textwrap.wrap(default, 150)))  # one nominal position per follower: wrapped
    _lay_out(fig, "scatter", tight)
    return fig


def flight(t_tick, window, on_time, t, mass, delta_v, wheel_speed, title=None, fig=None, tight=True):
    """The flight software's work: each thruster's firings (a bar from its window's start for its on-time; rows
    follower by follower), the propellant spent and the delta-v per follower, the wheel speeds."""
    _, tlabel = time_axis(t)
    k = {"time [h]": 1.0 / 3600.0, "time [min]": 1.0 / 60.0}.get(tlabel, 1.0)  # seconds to the axis' unit
    fig = _new_figure("flight", mass.shape[1]) if fig is None else fig
    ax_fire, ax_prop, ax_wheel = fig.axes
    K, n, J = on_time.shape
    labels = []
    for i in range(n):
        for j in range(J):
            row = i * J + j
            fired = on_time[:, i, j] > 0
            ax_fire.broken_barh(list(zip(window[fired] * k, on_time[fired, i, j] * k, strict=True)), (row - 0.4, 0.8),
                                color=f"C{i % 10}")
            labels.append(f"f{i} t{j}")
    if J and n:
        ax_fire.set_yticks(range(n * J), labels, fontsize="x-small")
    ax_fire.set_ylabel("thruster firings")
    ax_fire.set_title("Firing timeline (bars: on-time in each control window)")
    tt = np.asarray(t) * k
    for i in range(n):
        ax_prop.plot(tt, (mass[0, i] - mass[:, i]) * 1e3, color=f"C{i % 10}", label=f"follower {i}: propellant")
    ax_prop.set_ylabel("propellant spent [g]")
    ax_dv = ax_prop.twinx()
    for i in range(n):
        ax_dv.plot(tt, delta_v[:, i], color=f"C{i % 10}", ls="--", label=f"follower {i}: delta-v")
    ax_dv.set_ylabel("delta-v [m/s] (dashed)")
    ax_prop.legend(fontsize="small", loc="upper left")
    ax_prop.grid(True, alpha=0.3)
    W = wheel_speed.shape[-1]
    for i in range(n):
        for w in range(W):
            ax_wheel.plot(tt, wheel_speed[:, i, w], color=f"C{(i * W + w) % 10}", label=f"follower {i} wheel {w}")
    if W:
        ax_wheel.legend(fontsize="small", ncols=max(1, min(4, n * W)), loc="upper left")
    else:
        ax_wheel.text(0.5, 0.5, "no reaction wheels", transform=ax_wheel.transAxes, ha="center", va="center")
    ax_wheel.set_ylabel("wheel speed [rad/s]")
    ax_wheel.grid(True, alpha=0.3)
    ax_wheel.set_xlabel(tlabel)
    fig.suptitle(title or "Flight software: firings, propellant and delta-v, wheel speeds")
    _lay_out(fig, "flight", tight)
    return fig


BUILDERS = {"translation": translation, "rotation": rotation, "roe": roe, "envelopes": envelopes,
            "scatter": scatter, "flight": flight}


def _pixels(fig):
    """``fig`` drawn by ``savefig`` (its colours and settings) at :data:`DPI`: (H, W, 4) uint8."""
    buf = io.BytesIO()
    fig.savefig(buf, format="rgba", dpi=DPI)  # the pixels, row by row, as savefig draws them for a PNG
    width = int(fig.get_figwidth() * DPI)  # what the Agg canvas is at this resolution (its int of the width)
    return np.frombuffer(buf.getbuffer(), np.uint8).reshape(-1, width, 4)


def checked_pixels(fig):
    """The pixels of ``fig``, laid out with its usual margins (``tight=False``), drawn and checked (:func:`_fits`);
    where a text does not fit, laid out with ``tight_layout`` and drawn again."""
    rgba = _pixels(fig)
    if not _fits(fig):
        _tight(fig)
        rgba = _pixels(fig)
    return rgba


def png_bytes(fig, rgba=None) -> bytes:
    """``fig`` as a PNG at :data:`DPI` (``rgba``: its pixels, :func:`_pixels`, where already drawn), encoded here,
    as RGB where the drawing is opaque (the figures are: a fifth less time to encode than RGBA, and a tenth smaller
    files)."""
    import matplotlib
    from PIL import Image, PngImagePlugin

    rgba = _pixels(fig) if rgba is None else rgba
    image = Image.fromarray(rgba[..., :3] if np.all(rgba[..., 3] == 255) else rgba)
    info = PngImagePlugin.PngInfo()  # what matplotlib's own PNGs say
    info.add_text("Software", f"Matplotlib version{matplotlib.__version__}, https://matplotlib.org/")
    out = io.BytesIO()
    image.save(out, format="png", dpi=(DPI, DPI), pnginfo=info)
    return out.getvalue()


def render(kind: str, kwargs: dict, fig=None) -> bytes:
    """Draw the figure ``kind`` from ``kwargs`` and return its PNG bytes (the figure is closed); ``fig``: its empty
    figure made ahead (:func:`prepare`), else made here."""
    fig = _new_figure(kind, followers_of(kind, kwargs), DPI) if fig is None else fig
    try:
        BUILDERS[kind](**kwargs, fig=fig, tight=False)  # the usual margins (MARGINS), checked once drawn
        return png_bytes(fig, checked_pixels(fig))
    finally:
        _pyplot().close(fig)


# the figure process's protocol, on its standard input and output (a forked sibling: on the two pipes it is given):
# messages of an 8-byte length and a pickle. In: ("prepare", kind, followers) (make that empty figure ahead:
# prepare), ("draw", kind, kwargs), or None to stop. Out: ("ready", pid) once matplotlib is imported, then per figure
# drawn ("png", bytes) or ("error", "Type: message").

def send(stream, message) -> None:
    """Write one message (a picklable object) to the binary ``stream``."""
    blob = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(blob)) + blob)
    stream.flush()


def receive(stream):
    """Read one message from the binary ``stream``; EOFError when it is closed."""
    head = stream.read(8)
    if len(head) < 8:
        raise EOFError("the other process closed the stream")
    (size,) = struct.unpack("<Q", head)
    blob = stream.read(size)
    if len(blob) < size:
        raise EOFError("the other process closed the stream")
    return pickle.loads(blob)


NICENESS = 10
"""How much lower a figure process's scheduling priority is than the command's: it draws on the cores the command
leaves idle (while it imports, traces or waits) and takes about a tenth of a core the command computes on. Measured
on 2 cores: a cold 1000-sample ``montecarlo`` spent 1.5 s more with the children at the command's priority, their
matplotlib imports competing with its tracing and compilation."""


def lower_priority() -> None:
    """This process :data:`NICENESS` lower in priority (POSIX; elsewhere, or where it fails, nothing): the figure
    processes from their start, the montecarlo command once its samples are solved, when the figures being drawn
    are what it waits for (then at the same priority as they are)."""
    if hasattr(os, "nice"):
        try:
            os.nice(NICENESS)
        except OSError:
            pass


def _serve(siblings: list[str]) -> int:
    """The figure process: import matplotlib, fork one sibling per ``"r,w"`` in ``siblings`` (the file descriptors
    of its two pipes: it reads jobs from r and writes replies to w), then serve on standard input and output. A
    sibling is a copy of this process with matplotlib already imported: a second figure process for the price of
    one import (:mod:`formation_jax.plots._process`)."""
    lower_priority()
    import matplotlib

    matplotlib.use("Agg")  # files only, whatever display the command's terminal has
    _pyplot()
    pipes = [tuple(int(fd) for fd in pair.split(",")) for pair in siblings]
    if pipes:
        import signal

        signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the system reaps a sibling that exits
    for i, (r, w) in enumerate(pipes):
        if os.fork() == 0:  # the sibling: its own pipes, none of this process's (whose ends stay the command's)
            for r2, w2 in pipes[i + 1:]:
                os.close(r2)
                os.close(w2)
            os.close(0)
            os.dup2(2, 1)
            return _answer(os.fdopen(r, "rb"), os.fdopen(w, "wb"))
        os.close(r)
        os.close(w)
    # the protocol on a private copy of standard output; anything printed (by Python or C) goes to stderr
    stdout = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    return _answer(sys.stdin.buffer, stdout)


def _answer(jobs, replies) -> int:
    """Draw every job read from ``jobs`` and write its reply to ``replies`` until told to stop."""
    send(replies, ("ready", os.getpid()))
    prepared: dict = {}  # (kind, followers) -> the empty figure made ahead
    while True:
        try:
            job = receive(jobs)
        except EOFError:
            return 0
        if job is None:
            return 0
        tag, kind, value = job
        if tag == "prepare":
            try:
                if (kind, value) not in prepared:
                    prepared[kind, value] = prepare(kind, value)
            except Exception:  # only an accelerator: the figure is then made when drawn, and an error shown there
                pass
            continue
        try:
            fig = prepared.pop((kind, followers_of(kind, value)), None)
            send(replies, ("png", render(kind, value, fig)))
        except Exception as err:  # reported to the command, which draws it itself and shows the error then
            send(replies, ("error", f"{type(err).__name__}: {err}"))


if __name__ == "__main__":
    sys.exit(_serve(sys.argv[1:]))
