r"""The two XLA options the package sets when it is imported: compile small while loops as single CPU kernels, and
compile their fused kernels with XLA's established emitters.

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

The second, ``--xla_cpu_use_fusion_emitters=false``, has XLA's CPU compiler emit each fused kernel with its
elemental emitters instead of the MLIR fusion emitters, which spend longer in compilation on the package's large
loop kernels: measured on jaxlib 0.10 (:data:`FUSION_MEASURED`, ``benchmarks/compile_time.py``), the Monte Carlo
chunk compiles in 5.1 s instead of 7.2 s on one core and ``simulate`` in 1.0 s instead of 1.4 s, with the same run
time (Monte Carlo groups, forward J and its gradient). XLA aborts the process on a flag it does not know, so it is
set only on the jaxlib versions where it was measured.

The options only change how XLA compiles, not what it computes, and only for the CPU backend. They are read from
the ``XLA_FLAGS`` environment variable when JAX creates its CPU backend (the first computation), so :func:`apply`
appends them to ``XLA_FLAGS`` at import unless

- ``XLA_FLAGS`` already sets ``xla_cpu_small_while_loop_byte_threshold`` or ``xla_cpu_use_fusion_emitters``
  (yours is kept, and the other option is still added);
- the environment variable ``FORMATION_JAX_KEEP_XLA_FLAGS`` is set to anything but ``""`` or ``"0"``;
- the installed jaxlib is outside :data:`MEASURED` (:data:`FUSION_MEASURED` for the second).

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


FUSION_OPTION = "xla_cpu_use_fusion_emitters"
FUSION_MEASURED = ((0, 10), (0, 10))
"""The jaxlib (major, minor) versions, first and last, where ``--xla_cpu_use_fusion_emitters=false`` was measured
(module docstring)."""


def jaxlib_version() -> tuple[int, int] | None:
    """The installed jaxlib's (major, minor), from its distribution metadata (None: unknown)."""
    import importlib.metadata

    try:
        major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
        return int(major), int(minor)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


def measured(version: tuple[int, int] | None, span: tuple = MEASURED) -> bool:
    """Whether the option was measured to help on this jaxlib (major, minor); ``span``: its first and last."""
    return version is not None and span[0] <= version <= span[1]


def with_fusion_option(flags: str) -> str:
    """``flags`` with ``--xla_cpu_use_fusion_emitters=false`` added; unchanged if it already names the option."""
    if FUSION_OPTION in flags:
        return flags
    return " ".join([*flags.split(), f"--{FUSION_OPTION}=false"])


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
    """Add the options to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``) on the jaxlib ``version`` (default:
    the installed one), each where it was measured; True if it changed it."""
    env = os.environ if environ is None else environ
    if env.get(OPT_OUT, "") not in ("", "0"):
        return False
    version = jaxlib_version() if version is None else version
    flags = env.get("XLA_FLAGS", "")
    new = with_option(flags) if measured(version) else flags
    if measured(version, FUSION_MEASURED):
        new = with_fusion_option(new)
    if new == flags:
        return False
    env["XLA_FLAGS"] = new
    return True
