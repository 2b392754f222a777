r"""The one XLA option the package sets when it is imported: compile small while loops as single CPU kernels.

Since JAX 0.7, XLA's CPU runtime runs a compiled program as a sequence of "thunks", one per fused kernel,
at a fixed cost of tens of nanoseconds each. A diffrax solve is a while loop over steps, each step a while
loop over Runge-Kutta stages, each stage a few hundred small kernels: for one formation (a state of 22
numbers) that fixed cost is most of the run time. XLA can instead compile a whole while loop into one
kernel, but only loops whose buffers are below ``xla_cpu_small_while_loop_byte_threshold`` (1 kB by
default). The loops of a diffrax solve are over that already for one formation (the step loop carries the
solver's and controller's state, the stage loop seven stage buffers per state leaf), and more so with more
followers, a cost state, forward-mode tangents or a Monte Carlo batch.

Raising the threshold was measured to help on the jaxlib versions of :data:`MEASURED` (``benchmarks/gradients.py``
and ``benchmarks/montecarlo.py``; the numbers are in ``benchmarks/README.md``): several times faster forward solves
and gradients, 20 to 30 % faster Monte Carlo batches, results equal to rounding (about 1e-15 relative). Other
jaxlib versions (an older runtime, or one not measured yet) are left alone: set the option yourself in
``XLA_FLAGS`` to try it there.

The option only changes how XLA schedules the code it compiles, not what it computes, and only for the
CPU backend. It is read from the ``XLA_FLAGS`` environment variable when JAX creates its CPU backend (the
first computation), so :func:`apply` appends it to ``XLA_FLAGS`` at import unless

- ``XLA_FLAGS`` already sets ``xla_cpu_small_while_loop_byte_threshold`` (yours is kept);
- the environment variable ``FORMATION_JAX_KEEP_XLA_FLAGS`` is set to anything but ``""`` or ``"0"``;
- the installed jaxlib is outside :data:`MEASURED`.

It must be in ``XLA_FLAGS`` before JAX's first computation: import formation_jax before computing anything with
JAX (JAX has no public way to ask whether its backends exist yet, so a late import cannot be detected; it only
loses the speed). Nothing else of JAX's configuration is changed on import.
"""

from __future__ import annotations

import os

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD_BYTES = 1_000_000_000
"""Loops below this many bytes become one kernel: in effect every loop of a formation solve."""
OPT_OUT = "FORMATION_JAX_KEEP_XLA_FLAGS"
_EXTRA = "--xla_backend_extra_options="
MEASURED = ((0, 7), (0, 10))
"""The jaxlib (major, minor) versions, first and last, where the option was measured to help: the thunk runtime
of XLA's CPU backend arrived in JAX 0.7; the package's benchmarks ran on 0.7 to 0.10."""


def jaxlib_version() -> tuple[int, int] | None:
    """The installed jaxlib's (major, minor), from its distribution metadata (None: unknown)."""
    import importlib.metadata

    try:
        major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


def measured(version: tuple[int, int] | None) -> bool:
    """Whether the option was measured to help on this jaxlib (major, minor)."""
    return version is not None and MEASURED[0] <= version <= MEASURED[1]


def with_option(flags: str, threshold: int = THRESHOLD_BYTES) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with the option added; unchanged if it already names the option.

    XLA reads ``--xla_backend_extra_options`` as one comma-separated ``key=value`` list, so the option
    joins an existing list rather than adding a second flag (which would replace the first)."""
    if OPTION in flags:
        return flags
    entry = f"{OPTION}={threshold}"
    parts = flags.split()
    for i, part in enumerate(parts):
        if part.startswith(_EXTRA):
            rest = part[len(_EXTRA):]
            parts[i] = _EXTRA + (f"{entry},{rest}" if rest else entry)
            return " ".join(parts)
    return " ".join([*parts, _EXTRA + entry])


def apply(environ=None, version: tuple[int, int] | None = None) -> bool:
    """Add the option to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``) on the jaxlib ``version`` (default:
    the installed one); True if it changed it."""
    env = os.environ if environ is None else environ
    if env.get(OPT_OUT, "") not in ("", "0"):
        return False
    if not measured(jaxlib_version() if version is None else version):
        return False
    flags = env.get("XLA_FLAGS", "")
    new = with_option(flags)
    if new == flags:
        return False
    env["XLA_FLAGS"] = new
    return True
