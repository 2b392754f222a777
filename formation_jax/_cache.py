"""The persistent compilation cache: :func:`enable_compilation_cache`.

Every new process compiles the package's programs again (seconds to tens of seconds: ``benchmarks/compile_time.py``)
for milliseconds of work. JAX can keep the compiled executables on disk (``jax_compilation_cache_dir``); this module
points it at the user's cache directory, for every program whatever its compile time. The ``formation-jax``
commands call it on start-up (``--no-cache`` turns it off); Python users call it once, before the first
simulation.

Where: ``$FORMATION_JAX_CACHE_DIR`` if set (empty, ``0``, ``off``, ``false`` or ``none``: no cache), else
``$XDG_CACHE_HOME/formation-jax``, else ``~/.cache/formation-jax``. The cache is only an accelerator: a directory
that cannot be created or written gives a warning and no cache, and an entry that cannot be read is compiled again
(JAX warns and goes on, ``jax_raise_persistent_cache_errors`` being off); results are the same either way, since the
cached executable is the one the compiler would build. JAX keys every entry by the program, the JAX and XLA
versions, the device kind and the compiler flags, so a stale entry is never used.
"""

from __future__ import annotations

import os
import tempfile
import warnings

__all__ = ["cache_directory", "enable_compilation_cache", "checks_without_callbacks", "checks_are_nan"]

ENV = "FORMATION_JAX_CACHE_DIR"
_OFF = {"", "0", "off", "false", "none", "no"}


def cache_directory() -> str | None:
    """The cache directory the environment asks for (module docstring); None: the cache is turned off."""
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in _OFF else os.path.abspath(os.path.expanduser(value))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "formation-jax")


def _writable(path: str) -> str | None:
    """None if ``path`` is a directory this process can write (created if needed), else why not."""
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".probe-"):
            pass
    except OSError as err:
        return f"{type(err).__name__}: {err}"
    return None


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str | None:
    """Keep JAX's compiled programs on disk, so the next process with the same programs does not compile them.

    Call it before the first simulation of the process (programs compiled earlier are not written back).

    Args:
        path: the cache directory; default :func:`cache_directory` (``$FORMATION_JAX_CACHE_DIR``, else
            ``$XDG_CACHE_HOME/formation-jax``, else ``~/.cache/formation-jax``).

    Returns:
        The directory in use, or None when the cache is off (turned off by the environment, or a directory that
        cannot be written: then with a warning, and everything works as without a cache).

    Example:
        >>> import formation_jax as fj
        >>> fj.enable_compilation_cache()  # doctest: +SKIP
        '/home/me/.cache/formation-jax'
    """
    import jax

    target = cache_directory() if path is None else os.path.abspath(os.fspath(path))
    if target is None:
        return None
    problem = _writable(target)
    if problem is not None:
        warnings.warn(f"formation-jax: compilation cache off, {target} cannot be written ({problem}); "
                      "every program will be compiled", RuntimeWarning, stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", target)
    # every program: the package's are compiled in 0.1 to 20 s, and even the small ones add up at start-up
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return target


def checks_without_callbacks() -> bool:
    """For the commands that report every failure from the results themselves (``simulate`` and ``montecarlo``
    solve with ``throw=False`` and read the result codes; ``tune`` and ``cost`` refuse a cost that is not finite):
    equinox's runtime checks become NaN outputs instead of host callbacks. JAX does not cache a program with a
    host callback, and diffrax checks its output times with one (``saveat.ts must be increasing``, which the
    package's grid always is): with the callbacks the main programs of these commands would be compiled in every
    process. Leaves an ``EQX_ON_ERROR`` the user set alone.
    Returns whether the checks were changed."""
    if os.environ.get("EQX_ON_ERROR") is not None:
        return False
    try:
        from equinox import _errors
    except ImportError:  # pragma: no cover - another equinox layout: keep the checks, lose the cache
        return False
    if getattr(_errors, "EQX_ON_ERROR", None) != "raise":
        return False
    _errors.EQX_ON_ERROR = "nan"
    return True


def checks_are_nan() -> bool:
    """Whether equinox's runtime checks are NaN outputs (no host callbacks) in this process."""
    try:
        from equinox import _errors
    except ImportError:  # pragma: no cover - another equinox layout
        return False
    return getattr(_errors, "EQX_ON_ERROR", None) == "nan"


def bytecode_directory(cache: str | os.PathLike) -> str:
    """Where the commands keep Python bytecode when Python is told not to write it beside the sources
    (:func:`keep_bytecode`)."""
    return os.path.join(os.fspath(cache), "pycache")


def keep_bytecode(cache: str | os.PathLike | None):
    """Where Python writes no bytecode (``PYTHONDONTWRITEBYTECODE`` or ``-B``: every module imported is compiled
    from source again, 0.4 s for the ``scipy.linalg`` that JAX imports to run a kept program), keep the bytecode of
    the modules this process imports from now on in the cache, ``pycache/`` (``sys.pycache_prefix``): nothing is
    written beside the installed packages. Returns a function that restores both settings (None: nothing
    changed, for instance with the cache off or bytecode written normally)."""
    import sys

    if cache is None or not sys.dont_write_bytecode:
        return None
    before = sys.dont_write_bytecode, sys.pycache_prefix
    sys.pycache_prefix, sys.dont_write_bytecode = bytecode_directory(cache), False

    def restore():
        sys.dont_write_bytecode, sys.pycache_prefix = before

    return restore
