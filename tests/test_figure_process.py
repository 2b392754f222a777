"""The commands' figure process (``formation_jax.plots._process``): the same files as drawing in-process, and
drawing in-process whenever the child is missing, dies or fails."""

import os
import sys
import time

import numpy as np
import pytest

from formation_jax.plots._process import FigureProcess
from formation_jax.plots.trajectory import write_figures


def _figures(tmp_path, name):
    t = np.linspace(0.0, 900.0, 16)
    p = np.stack([np.sin(t / 100.0), np.cos(t / 100.0), 0.1 * t], axis=-1)[:, None, :]
    d = np.concatenate([p, 2.0 * p], axis=-1)
    return [("translation", {"t": t, "p": p, "v": 0.01 * p, "title": "T", "target_position": np.zeros(3)},
             str(tmp_path / name / "a.png")),
            ("roe", {"t": t, "d": d, "margin": np.abs(p[..., 0]), "title": None}, str(tmp_path / name / "b.png"))]


@pytest.mark.parametrize("bytecode", [False, True])
def test_the_child_writes_what_this_process_draws(tmp_path, bytecode):
    here = write_figures(_figures(tmp_path, "here"))
    proc = FigureProcess.start(tmp_path / "cache" if bytecode else None)
    try:
        assert proc._children and all(c.alive() for c in proc._children)
        there = proc.write(_figures(tmp_path, "child"))
    finally:
        proc.close()
    for a, b in zip(here, there, strict=True):
        png = open(b, "rb").read()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and png == open(a, "rb").read()


def _wait_ready(proc):
    deadline = time.monotonic() + 60.0
    while any(c.pid is None and not c.gone for c in proc._children) and time.monotonic() < deadline:
        time.sleep(0.01)


def test_children_are_forked_from_one_import(tmp_path):
    proc = FigureProcess.start(children=2)
    try:
        _wait_ready(proc)
        pids = [c.pid for c in proc._children]
        assert len(pids) == 2 and None not in pids and len(set(pids)) == 2
        if hasattr(os, "fork") and sys.platform != "darwin":  # the second is the first one's fork
            assert proc._children[1] in proc._children[0].siblings
        figures = _figures(tmp_path, "two")
        owner = proc.submit(figures)
        assert owner == proc._children  # one figure each
        there = proc.collect(figures, owner)
    finally:
        proc.close()
    here = write_figures(_figures(tmp_path, "here"))
    assert all(open(a, "rb").read() == open(b, "rb").read() for a, b in zip(here, there, strict=True))


@pytest.mark.parametrize(("cores", "figures", "children"), [(1, 3, 1), (2, 3, 3), (2, 2, 2), (16, 5, 3)])
def test_a_command_starts_one_child_per_figure_on_more_than_one_core(tmp_path, cores, figures, children):
    from types import SimpleNamespace

    from formation_jax.plots._process import start_for_command

    args = SimpleNamespace(cache_dir=None)
    proc = start_for_command(args, cores, figures)
    try:
        assert args.figure_process is proc and len(proc._children) == children
        _wait_ready(proc)
        assert len({c.pid for c in proc._children} - {None}) == children
        drawn = _figures(tmp_path, "many") * 2  # more figures than children: they go round
        drawn = [(k, kw, path.replace(".png", f"{i}.png")) for i, (k, kw, path) in enumerate(drawn)]
        there = proc.write(drawn)
    finally:
        proc.close()
    here = write_figures(_figures(tmp_path, "here"))
    assert [open(p, "rb").read() for p in there] == [open(p, "rb").read() for p in here] * 2


def test_a_laid_out_figure_is_drawn_once_by_savefig(tmp_path):
    """``tight_layout`` leaves no layout engine behind, so ``savefig`` does not draw the figure a second time."""
    from formation_jax.plots import _draw

    (kind, kwargs, _), _ = _figures(tmp_path, "x")
    fig = _draw.BUILDERS[kind](**kwargs)
    assert fig.get_layout_engine() is None
    draws = []
    fig.canvas.mpl_connect("draw_event", draws.append)
    _draw.png_bytes(fig)
    assert len(draws) == 1


def _every_kind(n=2):
    """Arrays for every figure kind, ``n`` followers."""
    t = np.linspace(0.0, 900.0, 16)
    rng = np.random.default_rng(0)
    p = np.cumsum(rng.normal(size=(16, n, 3)), axis=0)
    q = rng.normal(size=(16, n, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    e = np.abs(p[..., 0])
    return {"translation": {"t": t, "p": p, "v": 0.01 * p},
            "rotation": {"t": t, "q": q, "euler_deg": 10.0 * p, "w": 1e-3 * p},
            "roe": {"t": t, "d": np.concatenate([p, -p], axis=-1), "margin": e},
            "envelopes": {"t": t, "p5": e, "p50": 2.0 * e, "p95": 3.0 * e, "mean": 2.5 * e, "solved": 9},
            "scatter": {"dp": rng.normal(size=(50, n, 3)), "p_nominal": p[-1], "t_final": 900.0}}


@pytest.mark.parametrize("kind", ["translation", "rotation", "roe", "envelopes", "scatter"])
def test_a_figure_made_ahead_draws_the_same_file_and_the_png_is_savefigs_drawing(kind):
    """A figure process makes its figure's axes ahead (``_draw.prepare``): the same file as one made when drawn.
    The PNG is encoded by the package (RGB: the figures are opaque), from the pixels ``savefig`` draws."""
    import io

    from PIL import Image

    from formation_jax.plots import _draw

    kwargs = _every_kind()[kind]
    png = _draw.render(kind, kwargs)
    assert _draw.render(kind, kwargs, _draw.prepare(kind, 2)) == png
    image = Image.open(io.BytesIO(png))
    assert image.mode == "RGB" and image.info["dpi"] == pytest.approx((_draw.DPI, _draw.DPI), abs=0.05)  # per metre
    fig = _draw._new_figure(kind, 2, _draw.DPI)
    _draw.BUILDERS[kind](**kwargs, fig=fig, tight=False)
    _draw.checked_pixels(fig)  # as render lays it out
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_draw.DPI)  # matplotlib's own PNG of the same figure: RGBA, opaque
    theirs = np.asarray(Image.open(buf))
    assert theirs.shape[:2] == (image.height, image.width) and np.all(theirs[..., 3] == 255)
    assert np.array_equal(np.asarray(image), theirs[..., :3])


def _texts_fit(fig) -> bool:
    """``_draw._fits`` of ``fig`` drawn as it is now."""
    from formation_jax.plots import _draw

    fig.canvas.draw()
    return _draw._fits(fig)


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("kind", ["translation", "rotation", "roe", "envelopes", "scatter"])
def test_a_figure_whose_texts_do_not_fit_its_usual_margins_is_laid_out_tight(kind, n):
    """``render`` draws with the usual margins (``_draw.MARGINS``) and checks the drawing. One follower's figures
    fit them; a title of three lines does not, and the figure is then laid out by ``tight_layout``, where it fits
    (as every figure does once ``render`` has laid it out)."""
    from formation_jax.plots import _draw

    usual = _every_kind(n)[kind]
    for kwargs, fits in ((usual, True if n == 1 else None), ({**usual, "title": "one\ntwo\nthree"}, False)):
        fig = _draw._new_figure(kind, n, _draw.DPI)
        _draw.BUILDERS[kind](**kwargs, fig=fig, tight=False)
        assert fits is None or _texts_fit(fig) == fits
        _draw.checked_pixels(fig)
        assert _texts_fit(fig)
        _draw._pyplot().close(fig)


def test_the_check_sees_texts_outside_the_figure_or_over_another_panel():
    from formation_jax.plots import _draw

    plt = _draw._pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(6, 3))
    a.set_ylabel("y")
    b.set_ylabel("a label")
    fig.subplots_adjust(left=0.2, right=0.95, wspace=0.4)
    assert _texts_fit(fig)
    fig.subplots_adjust(wspace=0.01)  # b's tick labels and label over a
    assert not _texts_fit(fig)
    fig.subplots_adjust(left=0.0, wspace=0.4)  # a's off the figure
    assert not _texts_fit(fig)
    plt.close(fig)


def test_children_make_their_figures_ahead_and_draw_the_same_files(tmp_path):
    proc = FigureProcess.start(children=2)
    try:
        figures = _figures(tmp_path, "ahead")
        proc.prepare(("translation", "roe"), 1)  # what each child will draw: the same files
        there = proc.write(figures)
        proc.prepare(("translation", "roe"), 1)  # each child is sent the other's figure: drawn all the same
        swapped = proc.write([(k, kw, path.replace(".png", "-2.png")) for k, kw, path in reversed(figures)])
    finally:
        proc.close()
    here = write_figures(_figures(tmp_path, "here"))
    assert [open(p, "rb").read() for p in there] == [open(p, "rb").read() for p in here]
    assert [open(p, "rb").read() for p in swapped] == [open(p, "rb").read() for p in reversed(here)]


@pytest.mark.parametrize("children", [1, 2])
def test_a_dead_child_is_replaced_by_this_process(tmp_path, children):
    proc = FigureProcess.start(children=children)
    _wait_ready(proc)
    for child in proc._children:
        child.kill()
    deadline = time.monotonic() + 60.0
    while any(c.alive() for c in proc._children) and time.monotonic() < deadline:
        time.sleep(0.01)
    paths = proc.write(_figures(tmp_path, "dead"))
    assert [open(p, "rb").read()[:4] for p in paths] == [b"\x89PNG"] * 2
    here = write_figures(_figures(tmp_path, "here"))
    assert all(open(a, "rb").read() == open(b, "rb").read() for a, b in zip(paths, here, strict=True))


def test_an_error_in_the_child_is_raised_here(tmp_path):
    bad = [("translation", {"t": np.zeros(3), "p": np.zeros((2, 1, 3)), "v": np.zeros((3, 1, 3))},
            str(tmp_path / "x.png"))]
    proc = FigureProcess.start()
    try:
        with pytest.raises(ValueError):  # matplotlib's own message about the shapes, from this process
            proc.write(bad)
        assert not (tmp_path / "x.png").exists()
        assert proc.write(_figures(tmp_path, "after"))  # the child still serves the next figures
    finally:
        proc.close()


def test_no_child_draws_here(tmp_path):
    paths = FigureProcess().write(_figures(tmp_path, "none"))
    assert all(open(p, "rb").read()[:4] == b"\x89PNG" for p in paths)


@pytest.mark.skipif(not hasattr(os, "nice"), reason="POSIX scheduling priorities")
def test_lower_priority_lowers_this_process_by_the_niceness():
    import subprocess

    code = ("import os; from formation_jax.plots._draw import NICENESS, lower_priority; before = os.nice(0); "
            "lower_priority(); assert os.nice(0) == min(before + NICENESS, 19), (before, os.nice(0))")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize(("argv", "orig", "want"), [
    (["/venv/bin/formation-jax", "simulate", "s.toml"], None, ["simulate", "s.toml"]),  # the console script
    (["-m", "simulate"], ["python", "-m", "formation_jax", "simulate"], ["simulate"]),  # python -m formation_jax
    (["-m", "montecarlo"], ["python", "-X", "importtime", "-B", "-m", "formation_jax", "montecarlo"], ["montecarlo"]),
    (["-m", "x"], ["python", "-m", "formation_jax.other", "x"], None),  # another module
    (["script.py", "-m", "formation_jax"], ["python", "script.py", "-m", "formation_jax"], None),  # a user script
    (["-c"], ["python", "-c", "import formation_jax"], None),
])
def test_early_start_recognises_only_the_command(monkeypatch, argv, orig, want):
    from formation_jax._cli import early

    monkeypatch.setattr(sys, "argv", argv)
    monkeypatch.setattr(sys, "orig_argv", orig or ["python", *argv])
    assert early.command_arguments() == want


@pytest.mark.skipif(not hasattr(os, "fork") or sys.platform == "darwin", reason="the early start forks siblings")
def test_early_children_are_taken_over_or_stopped(tmp_path, monkeypatch):
    from formation_jax._cli import early

    monkeypatch.setattr(sys, "argv", ["/venv/bin/formation-jax", "montecarlo", "s.toml", "--out", "x.npz"])
    monkeypatch.setenv("FORMATION_JAX_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(early, "usable_cores", lambda: 2)
    for extra in (["--no-plots"], ["-h"]):  # nothing to draw: nothing started
        monkeypatch.setattr(sys, "argv", sys.argv[:5] + extra)
        early.start()
        assert early.claim(tmp_path / "cache", 2) is None
    monkeypatch.setattr(sys, "argv", sys.argv[:5])
    early.start()  # two figures: two children, one forked from the other
    proc = FigureProcess.start(tmp_path / "cache", 2)
    try:
        assert len(proc._children) == 2 and proc._children[1] in proc._children[0].siblings
        assert early._spawned == {}  # taken over
        _wait_ready(proc)
        there = proc.write(_figures(tmp_path, "early"))
    finally:
        proc.close()
    here = write_figures(_figures(tmp_path, "here"))
    assert [open(p, "rb").read() for p in there] == [open(p, "rb").read() for p in here]
    early.start()
    spawned = early._spawned["proc"]
    assert early.claim(tmp_path / "other-cache", 2) is None  # started for another command: stopped
    assert spawned.wait(timeout=60) != 0 and early._spawned == {}
    early.start()
    spawned = early._spawned["proc"]
    early.release()  # the command failed before it drew anything
    assert spawned.wait(timeout=60) != 0 and early._spawned == {}
