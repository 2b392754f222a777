"""A second process that draws a command's figures: :class:`FigureProcess`.

Importing matplotlib and drawing three figures takes about as long as the rest of a warm ``formation-jax simulate``
(``benchmarks/commands.py``), and one Python process cannot draw on two cores (matplotlib holds the GIL). So the
commands start :mod:`formation_jax.plots._draw` as a script in a child process the moment they start: it imports
matplotlib on the second core while the command imports JAX and solves, then draws the figures it is sent while
the command writes its other files. The PNG bytes come back and the command writes them (atomically, like every
file of the package).

It is only an accelerator: if the child cannot start, dies, stops answering or reports an error, the command
draws the figure itself (so a real error is raised there, with its traceback), and the files are the same.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading

from .._io.atomic import atomic_open
from . import _draw
from .trajectory import write_figures

__all__ = ["FigureProcess", "of_command"]

TIMEOUT_S = 120.0
"""The longest wait for one figure before the command draws it itself."""


class FigureProcess:
    """The figure process of one command: :meth:`start` it early, :meth:`write` the figures at the end."""

    def __init__(self, proc: subprocess.Popen | None):
        self._proc = proc
        self._replies: queue.Queue = queue.Queue()
        if proc is not None:
            threading.Thread(target=self._read, daemon=True).start()

    @classmethod
    def start(cls) -> FigureProcess:
        """Start the child (never raises: without it the figures are drawn in this process)."""
        env = dict(os.environ, MPLBACKEND="Agg")
        try:
            # -P: the script's folder (this package's plots/) is not put on sys.path
            proc = subprocess.Popen([sys.executable, "-P", _draw.__file__], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, env=env)
        except (OSError, ValueError):
            proc = None
        return cls(proc)

    def _read(self) -> None:
        try:
            while True:
                self._replies.put(_draw.receive(self._proc.stdout))
        except Exception:  # EOF or a broken stream: the child is gone
            self._replies.put(None)

    def _alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def write(self, figures: list[tuple[str, dict, str]]) -> list[str]:
        """Draw every (kind, arrays, path) and write it atomically; returns the paths."""
        sent = 0
        if self._alive():
            def feed():  # a thread: a large job fills the pipe while the child writes a reply
                try:
                    for kind, kwargs, _ in figures:
                        _draw.send(self._proc.stdin, (kind, kwargs))
                except OSError:
                    pass

            threading.Thread(target=feed, daemon=True).start()
            sent = len(figures)
        paths = []
        for i, (kind, kwargs, path) in enumerate(figures):
            png = self._reply() if i < sent else None
            if png is None:  # no child, or it failed on this figure: draw it here
                write_figures([(kind, kwargs, path)])
            else:
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
                with atomic_open(path, "wb") as fh:
                    fh.write(png)
            paths.append(path)
        return paths

    def _reply(self) -> bytes | None:
        while self._proc is not None:
            try:
                message = self._replies.get(timeout=TIMEOUT_S)
            except queue.Empty:
                self.close()
                return None
            if message is None:  # the child is gone
                self.close()
                return None
            tag, value = message
            if tag == "png":
                return value
            if tag == "error":
                return None
        return None

    def close(self) -> None:
        """Stop the child (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            if proc.poll() is None:  # it exits on its own once told (the command does not wait for that)
                _draw.send(proc.stdin, None)
                proc.stdin.close()
        except Exception:
            proc.kill()


def of_command(args) -> FigureProcess:
    """The figure process a command started (``args.figure_process``, :func:`formation_jax._cli.main.main`), or
    drawing in this process where it has none."""
    return getattr(args, "figure_process", None) or FigureProcess(None)
