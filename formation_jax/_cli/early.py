"""A command's figure processes started before the command imports JAX: :func:`start`, :func:`claim`.

The figure processes (:mod:`formation_jax.plots._process`) import matplotlib, 1 to 1.5 s on a 2-core machine, and
then wait for the figures. Started by the command once ``formation_jax`` is imported (which imports JAX), their
import ran beside the command's solve, and a warm ``simulate`` waited for it before its figures could be drawn.
So ``formation_jax/__init__.py`` calls :func:`start` before it imports anything else: where the process is the
``formation-jax`` command (its console script, or ``python -m formation_jax``) and the subcommand draws figures,
the children start there and import matplotlib beside JAX's import, on the other core. The command takes them
over when it would have started its own (:func:`claim`, from
:func:`formation_jax.plots._process.FigureProcess.start`); children it never claims (it failed first) are stopped
(:func:`release`).

Standard library only, and it never raises: where it does nothing, the command starts its children as before.
"""

from __future__ import annotations

import os
import subprocess
import sys

FIGURES = {"simulate": ("translation", "rotation", "roe"), "montecarlo": ("scatter", "envelopes")}
"""The figures each subcommand draws, by kind (:data:`formation_jax.plots._draw.BUILDERS`) in the order it sends
them: one child each (:func:`children_for`), each told its kind ahead (``FigureProcess.prepare``)."""
MAX_CHILDREN = 3
"""At most this many figure processes for one command."""

_spawned: dict = {}  # what start() spawned: "key" (cache folder, children), "proc", "pipes"


def children_for(figures: int, cores: int) -> int:
    """One figure process per figure, :data:`MAX_CHILDREN` at most, and one only where a single core is usable:
    once the figures are sent the command only waits, and three figures drawn at once on two cores end after 1.5
    figures' time, where two processes (one drawing two) end after 2."""
    return 1 if cores <= 1 else max(1, min(MAX_CHILDREN, figures))


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity mask), else the machine's count."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def child_environment(cache_dir, siblings: int) -> dict:
    """The figure processes' environment: matplotlib's Agg backend; bytecode kept in the command's cache where
    Python is told to write none (``PYTHONPYCACHEPREFIX``: matplotlib is then not compiled from source at every
    import); single-threaded BLAS in a process that forks."""
    from .._cache import bytecode_directory

    env = dict(os.environ, MPLBACKEND="Agg")
    if cache_dir is not None and sys.flags.dont_write_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = bytecode_directory(cache_dir)
    if siblings:  # no thread pools in a process that forks (numpy's BLAS would start some)
        env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    return env


def forks() -> bool:
    """Whether a figure process can fork its siblings safely (POSIX but macOS)."""
    return hasattr(os, "fork") and sys.platform != "darwin"


def spawn(env: dict, siblings: int):
    """Start the figure process script (``plots/_draw.py``), which forks ``siblings`` more once it has imported
    matplotlib. Returns the process (jobs on its stdin, replies on its stdout) and, per sibling, this side's ends
    of its two pipes: (jobs write fd, replies read fd)."""
    pipes = [(os.pipe(), os.pipe()) for _ in range(siblings)]  # (jobs r, w), (replies r, w) of each sibling
    theirs = [(jobs[0], replies[1]) for jobs, replies in pipes]
    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "plots", "_draw.py")
    try:
        # -P: the script's folder (this package's plots/) is not put on sys.path
        proc = subprocess.Popen([sys.executable, "-P", script, *(f"{r},{w}" for r, w in theirs)],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                pass_fds=[fd for pair in theirs for fd in pair])
    except BaseException:
        for jobs, replies in pipes:
            for fd in (*jobs, *replies):
                os.close(fd)
        raise
    for r, w in theirs:
        os.close(r)
        os.close(w)
    return proc, [(jobs[1], replies[0]) for jobs, replies in pipes]


def command_arguments() -> list[str] | None:
    """This process's command-line arguments when it is the ``formation-jax`` command, else None: its console
    script, or ``python [options] -m formation_jax`` (the package is then imported while ``sys.argv[0]`` is
    still ``"-m"``)."""
    if sys.argv and os.path.basename(sys.argv[0]).removesuffix(".exe") == "formation-jax":
        return sys.argv[1:]
    orig = list(getattr(sys, "orig_argv", []))
    if not sys.argv or sys.argv[0] != "-m" or len(orig) < 2:
        return None
    i = 1
    while i < len(orig):  # the interpreter's own options, then -m MODULE
        arg = orig[i]
        if arg == "-m":
            return orig[i + 2:] if i + 1 < len(orig) and orig[i + 1] == "formation_jax" else None
        if arg in ("-X", "-W"):
            i += 2
        elif arg.startswith("-") and arg not in ("-c", "-"):
            i += 1
        else:
            return None
    return None


def start() -> None:
    """Start the figure processes now where this process is the ``formation-jax`` command and its subcommand
    draws figures (module docstring); nothing otherwise, or where anything goes wrong."""
    try:
        argv = command_arguments()
        if not argv or argv[0] not in FIGURES:
            return
        if any(a in ("--no-plots", "-h", "--help", "--distributed") for a in argv[1:]):
            return
        from .._cache import cache_directory

        cache = None if "--no-cache" in argv[1:] else cache_directory()
        children = children_for(len(FIGURES[argv[0]]), usable_cores())
        if children > 1 and not forks():  # no fork: one process each, which the command starts as before
            return
        siblings = children - 1
        proc, pipes = spawn(child_environment(cache, siblings), siblings)
        _spawned.update(key=(cache, children), proc=proc, pipes=pipes)
    except Exception:
        _spawned.clear()


def claim(cache_dir, children: int):
    """The process and sibling pipes :func:`start` spawned, if it spawned them for ``children`` children and the
    cache folder ``cache_dir`` (once: the caller owns them then); else None, and whatever it spawned is told to
    stop."""
    if not _spawned:
        return None
    key = (None if cache_dir is None else os.path.abspath(os.fspath(cache_dir)), children)
    spawned = dict(_spawned)
    _spawned.clear()
    if spawned["key"] == key:
        return spawned["proc"], spawned["pipes"]
    release(spawned)
    return None


def release(spawned: dict | None = None) -> None:
    """Stop what :func:`start` spawned and nobody claimed (it has drawn nothing: it is killed, and its siblings,
    if it forked them already, read the end of their pipes and exit)."""
    spawned = spawned if spawned is not None else dict(_spawned)
    _spawned.clear()
    if not spawned:
        return
    try:
        spawned["proc"].kill()
        spawned["proc"].wait(timeout=5.0)
    except Exception:
        pass
    for stream in (spawned["proc"].stdin, spawned["proc"].stdout):
        try:
            stream.close()
        except OSError:
            pass
    for fds in spawned["pipes"]:
        for fd in fds:
            try:
                os.close(fd)
            except OSError:
                pass
