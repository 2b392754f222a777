"""Traced programs kept on disk: :func:`cached_program` and :func:`enable_program_cache`.

The persistent compilation cache (:mod:`formation_jax._cache`) takes the compilation out of a new process, not the
tracing: JAX traces every jitted function again in every process, and for the package's solves tracing costs as
much as compiling (``benchmarks/compile_time.py``: 1 to 2.5 s for ``simulate``). This module keeps the traced
program too, as a serialized :class:`jax.export.Exported` (StableHLO), so a later process with the same program
deserializes it in milliseconds. Its executable is kept beside it (:func:`_keep_executable`, for this processor),
so a later process loads it whole: no lowering of the program, no compilation-cache lookup, and no LAPACK set-up
(an import of ``scipy.linalg``) for a program without LAPACK calls. Where an executable cannot be kept or read, the
program is lowered and its executable comes from the compilation cache.

A program is keyed by everything that determines it: the function, the tree structure of its arguments and every
non-array value in them (what ``equinox.filter_jit`` treats as static), the shape and dtype of every array, the
package's source code, the versions of JAX, jaxlib, diffrax and equinox, the float64 flag, the devices, the XLA
flags and equinox's error mode. Anything that cannot be keyed reliably (a non-array argument whose ``repr`` holds a
memory address, such as a lambda) or cannot be exported (a program with host callbacks) runs the plain jitted
function instead, so the cache only ever accelerates: a corrupt or unreadable entry is traced again, with a
warning, and results are those of the same program.

It is on only where the program has no host callbacks: the ``formation-jax`` commands turn it on together with the
compilation cache and equinox's NaN-mode checks (:func:`formation_jax._cache.checks_without_callbacks`). Calls
under a JAX transformation (arguments that are tracers) always take the plain path.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import threading
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["cached_program", "enable_program_cache", "program_cache_directory"]

_state: dict[str, Any] = {"dir": None, "source": None, "diffrax": None, "machine": None, "listening": False}
_FORMAT = 1  # bump when the entry layout changes


def enable_program_cache(directory: str | os.PathLike | None) -> str | None:
    """Keep traced programs under ``directory/programs`` (None: off). Returns the folder in use."""
    import importlib.util

    if directory is None or importlib.util.find_spec("flatbuffers") is None:  # JAX serializes with flatbuffers
        _state["dir"] = None
        return None
    path = os.path.join(os.fspath(directory), "programs")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        warnings.warn(f"formation-jax: traced-program cache off, {path} cannot be created ({err})", RuntimeWarning,
                      stacklevel=2)
        _state["dir"] = None
        return None
    _state["dir"] = path
    return path


def program_cache_directory() -> str | None:
    """The folder traced programs are kept in, None when the cache is off."""
    return _state["dir"]


def _source_hash() -> str:
    """A hash of the package's source files: any change to the code is another program."""
    if _state["source"] is None:
        root = os.path.dirname(os.path.abspath(__file__))
        h = hashlib.sha256()
        for folder, dirs, files in os.walk(root):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(folder, name)
                    h.update(os.path.relpath(path, root).encode())
                    with open(path, "rb") as fh:
                        h.update(fh.read())
        _state["source"] = h.hexdigest()
    return _state["source"]


def _environment() -> tuple:
    import importlib.metadata

    import equinox as eqx
    import jax
    import jaxlib

    try:
        from equinox import _errors

        on_error = getattr(_errors, "EQX_ON_ERROR", None)
    except ImportError:  # pragma: no cover - another equinox layout
        on_error = None
    devices = jax.devices()
    if _state["diffrax"] is None:  # its version, not the module: reading a program back imports no diffrax
        _state["diffrax"] = importlib.metadata.version("diffrax")
    return (_FORMAT, _source_hash(), jax.__version__, jaxlib.__version__, _state["diffrax"], eqx.__version__,
            bool(jax.config.jax_enable_x64), devices[0].platform, getattr(devices[0], "device_kind", ""),
            len(devices), jax.process_count(), os.environ.get("XLA_FLAGS", ""), on_error)


class _Entry:
    """One traced program in this process: the jitted call of the deserialized program, the output tree and, once
    made or read back, its executable (:meth:`executable`)."""

    def __init__(self, exported, out_tree, key: str, lapack: bool, traced_fn=None):
        import jax
        import numpy as np
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        # the inputs replicated on the program's devices (a shard_map program has several), stated explicitly:
        # otherwise a first call with fresh arrays and a second with the outputs of the first (committed to their
        # device) would be lowered and compiled twice
        # (several processes, jax.distributed: a one-device program runs on this process's own device, a program
        # over every device, the Monte Carlo chunk, on the global mesh)
        n = exported.nr_devices
        self.devices = jax.local_devices()[:n] if n <= jax.local_device_count() else jax.devices()[:n]
        mesh = Mesh(np.asarray(self.devices), ("devices",))
        self.sharding = NamedSharding(mesh, PartitionSpec())
        self.exported = exported
        self.call = jax.jit(exported.call, in_shardings=self.sharding)
        self.args = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in exported.in_avals]
        self.out_tree = out_tree
        self.key, self.lapack = key, lapack
        # the function just traced for the export (this process made the entry): lowered again from its trace,
        # which JAX keeps, rather than from the deserialized program (inlining the exported module costs
        # two and a half times as much: 1.9 s against 0.75 s for a Monte Carlo chunk on 2 cores)
        self.traced_fn = traced_fn
        self.compiled = None

    def lowered(self):
        """The program lowered for this process's devices: from the function traced for the export where this
        process traced it, else from the deserialized program."""
        import jax

        if self.traced_fn is not None:
            try:
                return jax.jit(self.traced_fn, in_shardings=self.sharding).trace(*self.args).lower()
            except Exception:  # only a shortcut: the deserialized program lowers the same computation
                pass
        return self.call.lower(*self.args)

    def executable(self):
        """The program's executable: read back whole from the cache where it is kept there (:func:`_read_executable`:
        no lowering, no compilation-cache lookup), else lowered and compiled, and kept. Where the executable came from
        JAX's compilation cache (the program was traced again, for instance by a new version of the package, but
        compiles to what the cache holds), it cannot be kept (:func:`_cache_hits`): it is compiled once more here,
        outside that cache (:func:`_compile_here`), and that one is kept. Otherwise every later process would lower
        the program and look it up in the compilation cache again (0.5 to 1 s for ``simulate`` on 2 cores)."""
        if self.compiled is None and _multiprocess():
            # several processes: each compiles its part of the program (through JAX's compilation cache); an
            # executable is not kept, it would be one process's
            self.compiled, self.traced_fn = self.lowered().compile(), None
        if self.compiled is None:
            compiled = _read_executable(self)
            if compiled is None:
                hits = _cache_hits()
                compiled = self.lowered().compile()
                if _cache_hits() != hits:  # read back from JAX's cache: serialized again, it would fail when run
                    here = _compile_here(self)
                    if here is not None:
                        compiled = here
                        _keep_executable(self, compiled)
                else:
                    _keep_executable(self, compiled)
            self.compiled, self.traced_fn = compiled, None  # the function closes over its first arguments
        return self.compiled

    def run(self, dynamic):
        import jax

        return self.executable()(*jax.device_put(dynamic, self.sharding))  # an executable does not place its inputs


def _multiprocess() -> bool:
    import jax

    return jax.process_count() > 1


def _skeleton(tree):
    """``tree`` with every leaf replaced by a 0-d numpy array: picklable, and it flattens to the same structure
    (a ``PyTreeDef`` itself is not picklable for equinox Modules)."""
    import jax
    import numpy as np

    leaves, treedef = jax.tree.flatten(tree)
    return jax.tree.unflatten(treedef, [np.zeros(()) for _ in leaves])


def cached_program(fn: Callable, name: str) -> Callable:
    """Wrap the jitted ``fn`` (an ``equinox.filter_jit`` function or a ``jax.jit`` one without static arguments):
    called with concrete arrays while the cache is on, the traced program comes from disk (module docstring);
    otherwise ``fn`` itself runs. ``name`` (unique in the package) is part of the key.

    The wrapper's ``precompile(*args, traced=None)`` (arrays or ``jax.ShapeDtypeStruct`` in place of them) traces
    or reads the program and compiles it ahead of its first call, for instance in a background thread while another
    program runs: the first call finds the executable made or read back. Returns whether it did. ``traced`` (a
    ``threading.Event``) is set once the program is traced (or it gave up): tracing holds the GIL, XLA's
    compilation does not, so a caller that waits for it before tracing another program has both compiling on two
    cores rather than both tracing on one."""
    memory: dict[str, _Entry] = {}

    def lookup(args):
        """(entry, the array arguments) for ``args``, or None where the plain path must run."""
        import equinox as eqx
        import jax

        def dynamic_leaf(x):
            return eqx.is_array(x) or isinstance(x, jax.ShapeDtypeStruct)

        leaves, treedef = jax.tree.flatten(args)
        where = [i for i, x in enumerate(leaves) if dynamic_leaf(x)]
        dynamic = [leaves[i] for i in where]
        if any(isinstance(x, jax.core.Tracer) for x in dynamic):
            return None
        static = [(i, repr(x)) for i, x in enumerate(leaves) if not dynamic_leaf(x)]
        text = repr((name, str(treedef), [(x.shape, str(x.dtype)) for x in dynamic], static, _environment()))
        if " at 0x" in text:  # an object keyed by its address: not the same program in another process
            return None
        key = hashlib.sha256(text.encode()).hexdigest()
        entry = memory.get(key)
        if entry is None:
            entry = _load(key) or _export(key, fn, leaves, treedef, where, dynamic)
            if entry is None:
                return None
            memory[key] = entry
        return entry, dynamic

    @functools.wraps(fn)
    def wrapper(*args):
        found = None if _state["dir"] is None else lookup(args)
        if found is None:
            return fn(*args)
        import jax

        entry, dynamic = found
        return jax.tree.unflatten(entry.out_tree, entry.run(dynamic))

    def precompile(*args, traced=None) -> bool:
        try:
            if _state["dir"] is None:
                return False

            try:
                found = lookup(args)
                if found is None:
                    return False
                if traced is not None:
                    traced.set()
                entry, _ = found
                entry.executable()
            except Exception:  # only an accelerator: the first call compiles as it would have
                return False
            return True
        finally:
            if traced is not None:
                traced.set()

    wrapper.uncached = fn  # type: ignore[attr-defined]
    wrapper.precompile = precompile  # type: ignore[attr-defined]
    return wrapper


def _path(key: str) -> str:
    return os.path.join(_state["dir"], key + ".exported")


def _load(key: str) -> _Entry | None:
    import jax

    path = _path(key)
    if not os.path.exists(path):
        return None
    try:
        with open(path, "rb") as fh:
            blob, skeleton = pickle.load(fh)
        exported = jax.export.deserialize(bytearray(blob))
    except Exception as err:  # a corrupt or foreign entry: trace again (it is rewritten)
        warnings.warn(f"formation-jax: traced program {path} cannot be read ({type(err).__name__}: {err}); "
                      "tracing it again", RuntimeWarning, stacklevel=3)
        return None
    return _Entry(exported, jax.tree.structure(skeleton), key, _uses_lapack(blob))


def _export(key: str, fn, leaves, treedef, where, dynamic) -> _Entry | None:
    import jax

    from ._io.atomic import atomic_open

    box = {}

    def flat(*values):
        full = list(leaves)
        for i, x in zip(where, values, strict=True):
            full[i] = x
        out = fn(*jax.tree.unflatten(treedef, full))
        out_leaves, box["tree"] = jax.tree.flatten(out)
        box["skeleton"] = _skeleton(out)
        return out_leaves

    try:
        exported = jax.export.export(jax.jit(flat))(*[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in dynamic])
        blob = bytes(exported.serialize())
    except Exception:  # not exportable (host callbacks, an unsupported primitive): the plain jitted path
        return None
    try:
        with atomic_open(_path(key), "wb") as fh:
            pickle.dump((blob, box["skeleton"]), fh, protocol=pickle.HIGHEST_PROTOCOL)
    except OSError as err:
        warnings.warn(f"formation-jax: traced program not kept ({err})", RuntimeWarning, stacklevel=3)
    return _Entry(exported, box["tree"], key, _uses_lapack(blob), traced_fn=flat)


_HITS = threading.local()


def _count_hit(event: str, **kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _HITS.count = getattr(_HITS, "count", 0) + 1


def _cache_hits() -> int:
    """How many executables this thread has read from JAX's compilation cache (a ``jax.monitoring`` listener,
    registered on first use; compilations report in the thread that compiles). An executable read from that cache
    is not kept: serialized again, it loads but fails when run ("Function ... not found", jaxlib 0.10), so only
    executables compiled in this process are."""
    if not _state["listening"]:
        import jax

        jax.monitoring.register_event_listener(_count_hit)
        _state["listening"] = True
    return getattr(_HITS, "count", 0)


def _compile_here(entry: _Entry):
    """``entry``'s program compiled in this process with JAX's compilation cache off (and nothing written to it), or
    None where that fails. A new jitted function of the program, so that no in-memory lowering or executable is
    reused; the cache is back on, as it was, before this returns."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    was = jax.config.jax_enable_compilation_cache
    try:
        jax.config.update("jax_enable_compilation_cache", False)
        compilation_cache.reset_cache()  # JAX decides once per process whether the cache is used: decided again
        call = entry.exported.call
        return jax.jit(lambda *args: call(*args), in_shardings=entry.sharding).lower(*entry.args).compile()
    except Exception:
        return None
    finally:
        jax.config.update("jax_enable_compilation_cache", was)
        compilation_cache.reset_cache()


def _uses_lapack(blob: bytes) -> bool:
    """Whether the serialized program calls JAX's CPU LAPACK kernels (their custom-call targets are named in it)."""
    return b"lapack_" in blob


def _machine() -> str:
    """What an executable is compiled for besides the program (already in its key): the processor, whose
    instruction set XLA compiles for (model name and feature flags on Linux)."""
    if _state["machine"] is None:
        import platform

        text = platform.machine() + platform.processor()
        try:
            with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
                seen = set()
                for line in fh:
                    name = line.split(":", 1)[0].strip()
                    if name in ("model name", "flags", "Features", "CPU part") and name not in seen:
                        seen.add(name)
                        text += line
        except OSError:
            pass
        _state["machine"] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return _state["machine"]


def _executable_path(entry: _Entry) -> str:
    return os.path.join(_state["dir"], f"{entry.key}.{_machine()}.xla")


_EXECUTABLE_MAGIC = b"formation-jax executable 1\n"


def _read_executable(entry: _Entry):
    """The executable kept for ``entry`` (:func:`_keep_executable`), or None: not kept, the cache is off, or it
    cannot be read (a warning; it is compiled again and rewritten). Its checksum is verified before XLA loads it,
    so a damaged file is never run. A program with LAPACK calls needs JAX's CPU LAPACK kernels set up first, which
    lowering it would have done."""
    if _state["dir"] is None:
        return None
    path = _executable_path(entry)
    if not os.path.exists(path):
        return None
    try:
        from jax.experimental import serialize_executable

        with open(path, "rb") as fh:
            data = fh.read()
        head = len(_EXECUTABLE_MAGIC)
        digest, payload = data[head:head + 32], data[head + 32:]
        if data[:head] != _EXECUTABLE_MAGIC or hashlib.sha256(payload).digest() != digest:
            raise ValueError("damaged (checksum)")
        if entry.lapack:
            from jax._src.lax import linalg

            linalg.initialize_lapack()
        serialized, in_tree, out_tree = pickle.loads(payload)
        return serialize_executable.deserialize_and_load(serialized, in_tree, out_tree,
                                                         execution_devices=entry.devices)
    except Exception as err:
        warnings.warn(f"formation-jax: kept executable {path} cannot be read ({type(err).__name__}: {err}); "
                      "compiling it again", RuntimeWarning, stacklevel=4)
        return None


def _keep_executable(entry: _Entry, compiled) -> None:
    """Write ``compiled`` beside its traced program (checksummed, atomically), for :func:`_read_executable`; a
    program XLA cannot serialize, or an unwritable folder, is simply not kept."""
    if _state["dir"] is None:
        return
    try:
        from jax.experimental import serialize_executable

        payload = pickle.dumps(serialize_executable.serialize(compiled), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # not serializable: read back through the compilation cache instead
        return
    from ._io.atomic import atomic_open

    try:
        with atomic_open(_executable_path(entry), "wb") as fh:
            fh.write(_EXECUTABLE_MAGIC + hashlib.sha256(payload).digest() + payload)
    except OSError as err:
        warnings.warn(f"formation-jax: executable not kept ({err})", RuntimeWarning, stacklevel=4)
