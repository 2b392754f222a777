"""Child processes that draw a command's figures: :class:`FigureProcess`.

Importing matplotlib and drawing three figures takes about as long as the rest of a warm ``formation-jax simulate``
(``benchmarks/commands.py``), and one Python process cannot draw on two cores (matplotlib holds the GIL). So the
commands start :mod:`formation_jax.plots._draw` as a script in child processes as soon as their input is checked
(one per figure, three at most, where more than one core is usable): they import matplotlib on the other cores
while the command solves, then draw the figures they are sent, in parallel, while the command writes its other
files. The PNG bytes come back and
the command writes them (atomically, like every file of the package). Where the system can fork a process safely
(Linux and the other POSIX systems but macOS), only the first child imports matplotlib and then forks the others,
so one import serves them all: on two cores the command computes while they import, and a second import is
CPU time taken from it. One child per figure even on two cores: once the figures are sent the command only waits,
and three figures drawn at once by three children end after 1.5 figures' time, where two children (one drawing
two) end after 2.

Where Python is told not to write bytecode (``PYTHONDONTWRITEBYTECODE``, so matplotlib is compiled from source at
every import) and the command has its cache directory, the children keep their bytecode in ``pycache/`` there
(``PYTHONPYCACHEPREFIX``): the second command imports matplotlib three times faster, and nothing is written
beside the installed packages.

It is only an accelerator: if a child cannot start, dies, stops answering or reports an error, the command draws
the figure itself (so a real error is raised there, with its traceback), and the files are the same.
"""

from __future__ import annotations

import os
import queue
import signal
import threading

from . import _draw
from .trajectory import write_figures, write_png

__all__ = ["FigureProcess", "of_command", "start_for_command"]

TIMEOUT_S = 120.0
"""The longest wait for one figure before the command draws it itself."""


class _Channel:
    """One figure process as the command sees it: the pipe it reads jobs from, the pipe it replies on, and the
    thread that reads its replies."""

    def __init__(self, jobs, replies):
        self.jobs, self.replies_stream = jobs, replies
        self.pid: int | None = None  # from its "ready" message
        self.gone = False  # its replies ended: it exited, died or closed them
        self.replies: queue.Queue = queue.Queue()
        self._sending = threading.Lock()  # one message at a time on the jobs pipe
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            while True:
                message = _draw.receive(self.replies_stream)
                if message[0] == "ready":
                    self.pid = message[1]
                self.replies.put(message)
        except Exception:  # EOF or a broken stream: the process is gone
            self.gone = True
            self.replies.put(None)

    def alive(self) -> bool:
        return self.jobs is not None and not self.gone

    def feed(self, messages) -> None:
        """Send ``messages`` (:mod:`formation_jax.plots._draw`'s protocol) from a thread: a large job fills the pipe
        while the child writes a reply."""
        stream = self.jobs
        if stream is None:  # closed: its figures are drawn by the command
            return

        def run():
            try:
                for message in messages:
                    with self._sending:
                        _draw.send(stream, message)
            except (OSError, ValueError):
                pass

        threading.Thread(target=run, daemon=True).start()

    def reply(self) -> bytes | None:
        """The next figure's PNG bytes, or None (the child failed on it, is gone or timed out)."""
        while self.jobs is not None:
            try:
                message = self.replies.get(timeout=TIMEOUT_S)
            except queue.Empty:
                self.kill()
                return None
            if message is None:
                self.close()
                return None
            tag, value = message
            if tag == "png":
                return value
            if tag == "error":
                return None
        return None

    def close(self) -> None:
        """Tell it to stop (it exits on its own once told: the command does not wait for that)."""
        jobs, self.jobs = self.jobs, None
        if jobs is None:
            return
        try:
            if not self.gone:
                _draw.send(jobs, None)
            jobs.close()
        except Exception:
            self.kill()

    def kill(self) -> None:
        """Stop it now (it is then gone, and its figures are drawn by the command)."""
        self.close_streams()
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except OSError:  # already gone
                pass

    def close_streams(self) -> None:
        jobs, self.jobs = self.jobs, None
        try:
            if jobs is not None:
                jobs.close()
        except OSError:
            pass


class _Child(_Channel):
    """A figure process started for the command (:func:`formation_jax._cli.early.spawn`), which forks its
    siblings once it has imported matplotlib (``pipes``: this side's ends of each sibling's two pipes, where the
    system can fork: :func:`formation_jax.plots._draw._serve`)."""

    def __init__(self, proc, pipes):
        self.proc = proc
        super().__init__(proc.stdin, proc.stdout)
        self.siblings = [_Channel(os.fdopen(jobs, "wb"), os.fdopen(replies, "rb")) for jobs, replies in pipes]

    def alive(self) -> bool:
        return super().alive() and self.proc.poll() is None

    def kill(self) -> None:
        self.close_streams()
        self.proc.kill()


class FigureProcess:
    """The figure children of one command: :meth:`start` them early, :meth:`write` the figures at the end."""

    def __init__(self, children: list[_Channel] | None = None):
        self._children = list(children or [])
        self._sent = 0  # figures submitted so far: the next one goes to the next child

    @classmethod
    def start(cls, cache_dir: str | os.PathLike | None = None, children: int = 1) -> FigureProcess:
        """Start ``children`` children (never raises: without them the figures are drawn in this process);
        ``cache_dir``: the command's cache directory, for their bytecode (module docstring)."""
        from .._cli import early

        children = max(1, children)
        # one child imports matplotlib and forks the others (copies with it imported: one import for them all)
        siblings = children - 1 if early.forks() else 0
        started: list[_Channel] = []
        claimed = early.claim(cache_dir, children)  # started before JAX was imported, for this command
        if claimed is not None:
            child = _Child(*claimed)
            return cls([child, *child.siblings])
        env = early.child_environment(cache_dir, siblings)
        for i in range(children - siblings):
            try:
                child = _Child(*early.spawn(env, siblings if i == 0 else 0))
            except (OSError, ValueError):
                break
            started += [child, *child.siblings]
        return cls(started)

    def _owners(self, count: int) -> list:
        """The children the next ``count`` figures go to: the live ones in turn, from the last figure's."""
        live = [c for c in self._children if c.alive()]
        return [live[(self._sent + i) % len(live)] if live else None for i in range(count)]

    def prepare(self, kinds, followers: int) -> None:
        """Have the children make the empty figures of the next figures :meth:`submit` will send (``kinds``, in
        that order, of ``followers`` followers) while the command solves (:func:`formation_jax.plots._draw.prepare`):
        about a quarter of each figure's time, out of the wait for the files. A figure sent to another child than
        this one expected is drawn all the same."""
        for kind, child in zip(kinds, self._owners(len(kinds)), strict=True):
            if child is not None:
                child.feed([("prepare", kind, int(followers))])

    def submit(self, figures: list[tuple[str, dict, str]]) -> list:
        """Send every (kind, arrays, path) to be drawn and return at once, so that the command writes its other
        files meanwhile; :meth:`collect` writes them. The figures go to the live children in turn, carrying on
        from the last call's (two calls of one figure each go to two children)."""
        owner = self._owners(len(figures))
        self._sent += len(figures)
        for child in {id(o): o for o in owner if o is not None}.values():
            child.feed([("draw", kind, kwargs) for (kind, kwargs, _), o in zip(figures, owner, strict=True)
                        if o is child])
        return owner

    def collect(self, figures: list[tuple[str, dict, str]], owner: list) -> list[str]:
        """Write every figure :meth:`submit` sent (``owner``: what it returned) atomically, drawing here the ones
        no child delivered; returns the paths."""
        paths = []
        for (kind, kwargs, path), child in zip(figures, owner, strict=True):
            png = None if child is None else child.reply()
            if png is None:  # no child, or it failed on this figure: draw it here
                write_figures([(kind, kwargs, path)])
            else:
                write_png(path, png)
            paths.append(path)
        return paths

    def write(self, figures: list[tuple[str, dict, str]]) -> list[str]:
        """Draw every (kind, arrays, path) and write it atomically (:meth:`submit`, then :meth:`collect`); returns
        the paths."""
        return self.collect(figures, self.submit(figures))

    def close(self) -> None:
        """Stop the children (idempotent)."""
        for child in self._children:
            child.close()


def start_for_command(args, cores: int, figures: int) -> FigureProcess:
    """Start a command's figure processes once its input is checked (or take over those started before JAX was
    imported, :mod:`formation_jax._cli.early`): one per figure it will draw (``figures``), three at most, and one
    only where a single core is usable (``cores``; :func:`formation_jax._cli.early.children_for`;
    ``args.cache_dir``: its cache directory), kept as ``args.figure_process`` for :func:`of_command`; the command
    closes them when it ends."""
    from .._cli.early import children_for

    args.figure_process = FigureProcess.start(getattr(args, "cache_dir", None), children_for(figures, cores))
    return args.figure_process


def of_command(args) -> FigureProcess:
    """The figure children a command started (:func:`start_for_command`), or drawing in this process where it has
    none."""
    return getattr(args, "figure_process", None) or FigureProcess()
