"""Thruster pulse modulators in Basilisk's function form: requested forces to on-times, tick by tick.

Two modulators of Basilisk's flight software (the ``fswAlgorithms/effectorInterfaces`` modules), written as
functions of a whole sequence of requests so that the thruster models of this project can be checked against
them (``shared/spec/conventions.md``, "Flight software"):

- :func:`schmitt_on_times`: ``thrFiringSchmitt``, a Schmitt trigger around the minimum on-time;
- :func:`remainder_on_times`: ``thrFiringRemainder``, requests below the minimum on-time carried to the next tick.

Both take the requested force of each thruster at each control tick, ``force_N`` of shape (ticks, thrusters),
and return the on-time requests of the same shape, as Basilisk's ``THRArrayOnTimeCmdMsgPayload.OnTimeRequest``:
*unclipped*, so a request of a whole period (or more) comes back as Basilisk's oversaturated 1.1 period. The
state of the modules (the Schmitt trigger's last on/off state, the remainder) is carried from tick to tick as in
the C code and starts as after Basilisk's ``Reset()`` (off, no remainder).

Source: Basilisk (AVSLab/basilisk, ISC licence), ``src/fswAlgorithms/effectorInterfaces/thrFiringSchmitt/
thrFiringSchmitt.c`` and ``thrFiringRemainder/thrFiringRemainder.c``, read at commit ``babdff7a6`` (v2.11.0-154,
2026-07; the update functions unchanged in substance since 2021, the 2025 change being the overflow-safe
``diffNanoToSec``), with their unit tests ``_UnitTest/test_thrFiringSchmitt.py`` and
``_UnitTest/test_thrFiringRemainder.py``, whose sequences ``tests/test_actuators.py`` reproduces.

Two differences from running the Basilisk modules, both by this project's convention:

- **Every tick has a control period.** Basilisk's ``Update`` learns the period from the previous call's time
  (``prevCallTime``): its first call after ``Reset()`` outputs ``2.0 * baseThrustState`` (0 when on-pulsing)
  without reading the request or touching the state, and, because ``prevCallTime == 0`` is its "no previous call"
  mark, a first call at time 0 leaves the next call without a period too. Here tick 0 already uses ``period_s``:
  tick ``k`` of these functions is the module's ``k + 1``-th call with a period, from the state ``Reset()``
  leaves (the calls without a period change no state).
- **On-pulsing only** (``baseThrustState = 0``, i.e. a thrust sign of +1). Basilisk's off-pulsing mode
  (``baseThrustState = 1``) only adds the maximum thrust to the request before anything else; pass
  ``force_N + max_thrust_N`` for it.

The functions are pure JAX (a :func:`jax.lax.scan` over ticks, vectorised over thrusters), jit-able and
vmap-able, in float64. Between the switching points (the Schmitt trigger's and the remainder's thresholds, a
whole period) they are smooth in the maximum thrust, the period and the minimum on-time and linear in the
forces, and differentiable there (a remainder's pulse in every request that went into it); the on/off decisions
themselves have no gradient. They do the C's IEEE double arithmetic operation for operation (the same
divisions, no fused multiply-add), so on the CPU they give Basilisk's on-times bit for bit and decide every
threshold as it does, ties included.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

__all__ = ["schmitt_on_times", "remainder_on_times"]

OVERSATURATION = 1.1
"""Basilisk's on-time for a request of a whole control period or more, as a fraction of the period
("oversaturate to avoid numerical error", ``thrFiringSchmitt.c`` and ``thrFiringRemainder.c``)."""


def schmitt_on_times(
    force_N: Float[ArrayLike, "ticks thrusters"],
    *,
    max_thrust_N: Float[ArrayLike, " thrusters"] | float,
    period_s: Float[ArrayLike, ""] | float,
    min_on_time_s: Float[ArrayLike, " thrusters"] | float,
    level_on: Float[ArrayLike, " thrusters"] | float = 0.75,
    level_off: Float[ArrayLike, " thrusters"] | float = 0.25,
) -> Float[Array, "ticks thrusters"]:
    r"""On-times of Basilisk's ``thrFiringSchmitt`` (on-pulsing) for a sequence of force requests.

    At each tick $k$ and for each thruster, in the order of ``Update_thrFiringSchmitt``, with $F$ the maximum
    thrust, $\Delta t$ the control period, $t_{min}$ the minimum on-time and $s$ the thruster's last state
    (off before tick 0):

    1. $f = \max(f_k, 0)$ (no negative request);
    2. $t = f / F \, \Delta t$ (evaluated as ``f / F * dt``);
    3. if $t < t_{min}$: with the level $\ell = t / t_{min}$,

       - $\ell \ge$ ``level_on``: $s$ = on, $t = t_{min}$;
       - else $\ell \le$ ``level_off``: $s$ = off, $t = 0$;
       - else (between the levels) $t = t_{min}$ if $s$ is on, else $0$; $s$ unchanged;

    4. else if $t \ge \Delta t$: $s$ = on, $t = 1.1 \, \Delta t$;
    5. else: $s$ = on, $t$ unchanged.

    With ``min_on_time_s = 0`` step 3 never applies: the on-time is the ideal $\Delta t \, f / F$ below a
    whole period (the project's ``"none"`` modulator), $1.1 \, \Delta t$ from there on.

    Args:
        force_N: requested force of each thruster at each tick, (ticks, thrusters), N. Negative requests count as
            zero. For Basilisk's off-pulsing mode pass ``force_N + max_thrust_N``.
        max_thrust_N: each thruster's maximum thrust, > 0 (a scalar for all).
        period_s: the control period, > 0; every tick has one, the first included.
        min_on_time_s: the minimum on-time, >= 0 (Basilisk's ``thrMinFireTime``; here per thruster or scalar).
        level_on: the duty-cycle fraction of the minimum on-time at or above which the thruster switches on
            (Basilisk's ``level_on``; the project's ``[control] level_on`` default 0.75).
        level_off: the fraction at or below which it switches off, 0 <= ``level_off`` <= ``level_on`` (default 0.25).

    Returns:
        The on-time requests, (ticks, thrusters), s: $0$, $t_{min}$, in $[t_{min}, \Delta t)$ or $1.1 \Delta t$,
        not clipped to the period (with $t_{min} > \Delta t$, a minimum pulse is $t_{min}$, as in Basilisk).

    Raises:
        ValueError: ``force_N`` not 2-D; a parameter neither a scalar nor of shape (thrusters,) (the period: not a
            scalar); ``max_thrust_N`` or ``period_s`` not > 0, ``min_on_time_s`` < 0, ``level_off`` < 0 or
            ``level_off`` > ``level_on``. Parameters traced under :func:`jax.jit` are checked with
            :func:`equinox.error_if` instead.
        RuntimeError: JAX is not in float64 mode.

    Example:
        Basilisk's unit test's seventh thruster (0.5 s period, 0.5 N, 0.2 s minimum on-time): a 0.16 N request
        (level 0.8) switches it on, 0.11 N (level 0.55) keeps it on, 0.01 N switches it off, and then 0.11 N no
        longer switches it on.

        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import jax.numpy as jnp
        >>> from formation_jax import actuators
        >>> f = jnp.array([[0.16], [0.11], [0.11], [0.01], [0.11], [0.5]])
        >>> t = actuators.schmitt_on_times(f, max_thrust_N=0.5, period_s=0.5, min_on_time_s=0.2)
        >>> tuple(round(x, 12) for x in t[:, 0].tolist())
        (0.2, 0.2, 0.2, 0.0, 0.0, 0.55)

    Reference: Basilisk ``src/fswAlgorithms/effectorInterfaces/thrFiringSchmitt/thrFiringSchmitt.c``,
    ``Update_thrFiringSchmitt`` (commit ``babdff7a6``); its ``_UnitTest/test_thrFiringSchmitt.py``.
    """
    force, (F, t_min, l_on, l_off), dt = _prepare(
        "schmitt_on_times", force_N,
        {"max_thrust_N": max_thrust_N, "min_on_time_s": min_on_time_s, "level_on": level_on,
         "level_off": level_off},
        period_s,
    )
    fn = "schmitt_on_times"
    force = _check(force, fn, "level_off must be >= 0", lambda off: off < 0, level_off=l_off)
    force = _check(force, fn, "level_off must be <= level_on", lambda off, on: off > on, level_off=l_off,
                   level_on=l_on)

    def tick(on_last, f_k):
        return schmitt_tick(on_last, f_k, F, dt, t_min, l_on, l_off)

    on0 = jnp.zeros(force.shape[1], dtype=bool)  # Reset(): lastThrustState = BOOL_FALSE
    _, on_times = jax.lax.scan(tick, on0, force)
    return on_times


def remainder_on_times(
    force_N: Float[ArrayLike, "ticks thrusters"],
    *,
    max_thrust_N: Float[ArrayLike, " thrusters"] | float,
    period_s: Float[ArrayLike, ""] | float,
    min_on_time_s: Float[ArrayLike, " thrusters"] | float,
) -> Float[Array, "ticks thrusters"]:
    r"""On-times of Basilisk's ``thrFiringRemainder`` (on-pulsing) for a sequence of force requests.

    At each tick $k$ and for each thruster, in the order of ``Update_thrFiringRemainder``, with $F$ the maximum
    thrust, $\Delta t$ the control period, $t_{min}$ the minimum on-time and $r$ the remainder, a fraction of
    the minimum on-time ($r = 0$ before tick 0):

    1. $f = \max(f_k, 0)$;
    2. $t = f / F \, \Delta t + r \, t_{min}$ (evaluated as ``t = f / F * dt``, then ``t += r * t_min``); $r = 0$;
    3. if $t < t_{min}$: $r = t / t_{min}$, $t = 0$ (the request is kept for the next tick);
    4. else if $t \ge \Delta t$: $t = 1.1 \, \Delta t$ (what exceeds the period is not kept);
    5. else: $t$ unchanged.

    A fired pulse thus spends the whole remainder; what a tick cannot fire in a period is lost, as in Basilisk.
    With ``min_on_time_s = 0`` there is never a remainder: the on-time is $\Delta t \, f / F$ below a whole
    period (the project's ``"none"`` modulator), $1.1 \, \Delta t$ from there on.

    Args:
        force_N: requested force of each thruster at each tick, (ticks, thrusters), N. Negative requests count as
            zero. For Basilisk's off-pulsing mode pass ``force_N + max_thrust_N``.
        max_thrust_N: each thruster's maximum thrust, > 0 (a scalar for all).
        period_s: the control period, > 0; every tick has one, the first included.
        min_on_time_s: the minimum on-time, >= 0 (Basilisk's ``thrMinFireTime``; here per thruster or scalar).

    Returns:
        The on-time requests, (ticks, thrusters), s: $0$, in $[t_{min}, \Delta t)$ or $1.1 \Delta t$, not clipped
        to the period.

    Raises:
        ValueError: ``force_N`` not 2-D; a parameter neither a scalar nor of shape (thrusters,) (the period: not a
            scalar); ``max_thrust_N`` or ``period_s`` not > 0, or ``min_on_time_s`` < 0. Parameters traced
            under :func:`jax.jit` are checked with :func:`equinox.error_if` instead.
        RuntimeError: JAX is not in float64 mode.

    Example:
        Basilisk's unit test's second thruster: 0.05 N of 0.5 N for a quarter of the 0.2 s minimum on-time each
        0.5 s tick fires one minimum pulse every fourth tick.

        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import jax.numpy as jnp
        >>> from formation_jax import actuators
        >>> f = jnp.full((5, 1), 0.05)
        >>> t = actuators.remainder_on_times(f, max_thrust_N=0.5, period_s=0.5, min_on_time_s=0.2)
        >>> tuple(round(x, 12) for x in t[:, 0].tolist())
        (0.0, 0.0, 0.0, 0.2, 0.0)

    Reference: Basilisk ``src/fswAlgorithms/effectorInterfaces/thrFiringRemainder/thrFiringRemainder.c``,
    ``Update_thrFiringRemainder`` (commit ``babdff7a6``); its ``_UnitTest/test_thrFiringRemainder.py``.
    """
    force, (F, t_min), dt = _prepare(
        "remainder_on_times", force_N, {"max_thrust_N": max_thrust_N, "min_on_time_s": min_on_time_s}, period_s
    )

    def tick(carried, f_k):
        return remainder_tick(carried, f_k, F, dt, t_min)

    r0 = jnp.zeros(force.shape[1], dtype=force.dtype)  # Reset(): pulseRemainder = 0
    _, on_times = jax.lax.scan(tick, r0, force)
    return on_times


# ---- one tick (what the sampled loop of formation_jax._flight calls at each control tick)


def schmitt_tick(on_last, f_k, F, dt, t_min, l_on, l_off):
    """One tick of :func:`schmitt_on_times`: ``(the thrusters' new on/off state, their on-time requests)`` from
    the last state ``on_last`` (bool) and the requests ``f_k`` (the same shape)."""
    # "Do not allow thrust requests less than zero", then T_on = f / F * dt (see _divisor)
    t = jnp.where(f_k < 0.0, 0.0, f_k / _divisor(f_k < 0.0, F) * dt)
    below = t < t_min
    level = t / _divisor(~below, t_min)  # only looked at where t < t_min, so where t_min > 0
    switch_on = level >= l_on
    switch_off = level <= l_off
    # request below the minimum on-time: the Schmitt trigger (the first true test wins, as in the C's else-ifs)
    on_below = jnp.where(switch_on, True, jnp.where(switch_off, False, on_last))
    t_below = jnp.where(on_below, t_min, 0.0)
    saturated = t >= dt
    t_out = jnp.where(below, t_below, jnp.where(saturated, OVERSATURATION * dt, t))
    on_next = jnp.where(below, on_below, True)  # at or above the minimum on-time the thruster is on
    return on_next, t_out


def remainder_tick(carried, f_k, F, dt, t_min):
    """One tick of :func:`remainder_on_times`: ``(the carried remainder times the minimum on-time, the on-time
    requests)`` from the carried value and the requests ``f_k``."""
    # The carry is pulseRemainder * thrMinFireTime, formed when the remainder is stored (the product the C forms
    # at the next call). So the sum t + carried is, as in the C, of two rounded terms: neither is a product in the
    # loop's body (the clamp's select stands between f / F * dt and the sum, the carried product comes from the
    # previous tick), and the CPU compiler cannot fuse either into a multiply-add, rounded once, an ulp off, and
    # a tie decided differently: Basilisk's own unit test has one, four quarters of a minimum pulse.
    # "Do not allow thrust requests less than zero", then T_on = f / F * dt (see _divisor)
    t = jnp.where(f_k < 0.0, 0.0, f_k / _divisor(f_k < 0.0, F) * dt)
    t = t + carried  # "Add in remainder from the last control step"
    below = t < t_min
    remainder = jnp.where(below, t / _divisor(~below, t_min), 0.0)  # where t < t_min, so t_min > 0
    t_out = jnp.where(below, 0.0, jnp.where(t >= dt, OVERSATURATION * dt, t))
    return remainder * t_min, t_out


# ---- inputs


def _prepare(fn: str, force_N, per_thruster: dict, period_s):
    """Float64 arrays of the inputs, per-thruster parameters broadcast to (thrusters,), and the value checks
    that apply to both modulators (the force array, carrying the checks of traced values, comes back first)."""
    from ._scenario import _require_x64

    _require_x64()
    force = jnp.asarray(force_N, dtype=jnp.float64)
    if force.ndim != 2:
        raise ValueError(f"{fn}: force_N must be 2-D, (ticks, thrusters); got shape {force.shape}")
    n = force.shape[1]
    params = []
    for name, value in per_thruster.items():
        a = jnp.asarray(value, dtype=jnp.float64)
        if a.shape not in ((), (n,)):
            raise ValueError(f"{fn}: {name} must be a scalar or of shape ({n},) (one per thruster); "
                             f"got shape {a.shape}")
        params.append(jnp.broadcast_to(a, (n,)))
    dt = jnp.asarray(period_s, dtype=jnp.float64)
    if dt.shape != ():
        raise ValueError(f"{fn}: period_s must be a scalar; got shape {dt.shape}")
    values = dict(zip(per_thruster, params, strict=True))
    # written as "not good" so that a NaN fails too
    force = _check(force, fn, "max_thrust_N must be > 0", lambda v: ~(v > 0), max_thrust_N=values["max_thrust_N"])
    force = _check(force, fn, "period_s must be > 0", lambda v: ~(v > 0), period_s=dt)
    force = _check(force, fn, "min_on_time_s must be >= 0", lambda v: ~(v >= 0),
                   min_on_time_s=values["min_on_time_s"])
    return force, params, dt


def _divisor(unused, divisor):
    """``divisor`` where the quotient is used, 1 where it is not (``unused``: a 0/0 there would reach the gradient).

    Basilisk divides in IEEE double (f / F, t / t_min). XLA rewrites a division by a constant or by a broadcast
    (an unbatched parameter under vmap, a scalar parameter) into a multiplication by the reciprocal, which can be
    an ulp off and so decide a threshold differently; a divisor that is a select on the data is neither, and each
    division stays a division."""
    return jnp.where(unused, 1.0, divisor)


def _check(force, fn: str, message: str, bad, **values):
    """A ``ValueError`` now where the values are concrete and ``bad(*values)`` holds anywhere; where one is traced,
    the same check as :func:`equinox.error_if` on ``force`` (whose returned value the caller must use)."""
    try:
        concrete = {k: np.asarray(v) for k, v in values.items()}
    except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return eqx.error_if(force, jnp.any(bad(*values.values())), f"{fn}: {message}")
    if np.any(bad(*concrete.values())):
        got = ", ".join(f"{k} = {v.tolist()}" for k, v in concrete.items())
        raise ValueError(f"{fn}: {message}; got {got}")
    return force
