r"""The one XLA option the package sets when it is imported: compile small while loops as single CPU kernels.

Since JAX 0.7, XLA's CPU runtime runs a compiled program as a sequence of "thunks", one per fused kernel,
at a fixed cost of tens of nanoseconds each. A diffrax solve is a while loop over steps, each step a while
loop over Runge-Kutta stages, each stage a few hundred small kernels: for one formation (a state of 22
numbers) that fixed cost is most of the run time. XLA can instead compile a whole while loop into one
kernel, but only loops whose buffers are below ``xla_cpu_small_while_loop_byte_threshold`` (1 kB by
default). The loops of a diffrax solve are over that already for one formation (the step loop carries the
solver's and controller's state, the stage loop seven stage buffers per state leaf), and more so with more
followers, a cost state, forward-mode tangents or a Monte Carlo batch.

On the seed tuning scenario (``benchmarks/gradients.py``, 2-core x86_64, 3000 s) raising the threshold takes a
forward J from 11 to 1.5 ms and its reverse-mode gradient from 210 to 8.9 ms; Monte Carlo batches get 20 to 30 %
faster (``benchmarks/montecarlo.py``). Results agree to rounding (about 1e-15 relative).

The option only changes how XLA schedules the code it compiles, not what it computes, and only for the
CPU backend. It is read from the ``XLA_FLAGS`` environment variable when JAX creates its CPU backend (the
first computation), so :func:`apply` appends it to ``XLA_FLAGS`` at import unless

- ``XLA_FLAGS`` already sets ``xla_cpu_small_while_loop_byte_threshold`` (yours is kept);
- the environment variable ``FORMATION_JAX_KEEP_XLA_FLAGS`` is set to anything but ``""`` or ``"0"``;
- JAX's backends already exist (a computation ran before ``import formation_jax``): then it is too late,
  and a :class:`UserWarning` says how to get the speed back.
"""

from __future__ import annotations

import os
import warnings

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD_BYTES = 1_000_000_000
"""Loops below this many bytes become one kernel: in effect every loop of a formation solve."""
OPT_OUT = "FORMATION_JAX_KEEP_XLA_FLAGS"
_EXTRA = "--xla_backend_extra_options="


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


def apply(environ=None) -> bool:
    """Add the option to ``XLA_FLAGS`` in ``environ`` (default ``os.environ``); True if it changed it."""
    env = os.environ if environ is None else environ
    if env.get(OPT_OUT, "") not in ("", "0"):
        return False
    flags = env.get("XLA_FLAGS", "")
    new = with_option(flags)
    if new == flags:
        return False
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        warnings.warn(
            "formation_jax was imported after JAX created its backends, so XLA's CPU runtime keeps its default "
            f"1 kB {OPTION} and diffrax solves run about 5 times slower on the CPU. Import formation_jax before "
            f"the first JAX computation, or set XLA_FLAGS=\"{_EXTRA}{OPTION}={THRESHOLD_BYTES}\" before starting "
            f"Python (set {OPT_OUT}=1 to silence this).",
            UserWarning,
            stacklevel=3,
        )
        return False
    env["XLA_FLAGS"] = new
    return True
