r"""Gradient-based gain tuning through whole trajectories: :func:`tune`.

Minimises the tracking cost J (:func:`formation_jax.tracking_cost`) over the controller gains with optax
(Adam by default) on log-gains, $k = e^\theta$, so the gains stay positive. The gradient is taken in reverse
mode through the solver with :class:`formation_jax.DiscreteAdjoint` (the transposed accepted Runge-Kutta steps,
:func:`formation_jax.tracking_cost`'s default), measured cheaper than diffrax's ``RecursiveCheckpointAdjoint``
and than forward mode over the 12 gains (``benchmarks/gradients.py``). With
``samples > 1`` and a source of dispersed scenarios the cost is averaged over a vmapped batch of them at every
step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._programs import cached_program
from .._scenario import Scenario, Tuning, _require_x64
from .._solve.adjoint import OUT_OF_STEPS, DiscreteAdjoint
from .cost import default_adjoint, tracking_cost, tracking_cost_program

if TYPE_CHECKING:
    import optax


def with_gains(scenario: Scenario, kp, kd) -> Scenario:
    """The scenario with the controller gains replaced."""
    return eqx.tree_at(lambda s: (s.control.kp, s.control.kd), scenario, (kp, kd))


def dispersed_scenarios(scenario: Scenario, samples: int) -> Scenario:
    """The first ``samples`` Monte Carlo samples of ``scenario``'s ``[montecarlo]`` dispersions, stacked along
    a leading axis (sample k as in :func:`formation_jax.monte_carlo`)."""
    return _dispersed_cached(scenario, np.arange(samples))


@eqx.filter_jit
def _dispersed(scenario: Scenario, indices) -> Scenario:
    """:func:`dispersed_scenarios` of the samples ``indices``, as one program (the commands keep it): op by op, a
    ``tune`` with ``[montecarlo]`` lowered some ninety single operations in every run to draw its batch."""
    from .dispersion import draw_inputs, sample_key, with_inputs

    mc = scenario.montecarlo
    keys = jax.vmap(lambda k: sample_key(mc.seed, k))(indices)
    return jax.vmap(lambda key: with_inputs(scenario, draw_inputs(scenario, mc.dispersion, key)))(keys)


_dispersed_cached = cached_program(_dispersed, "tune.dispersed")


def _loss(theta, scenario: Scenario, batch: Scenario | None, adjoint):
    """J of the log-gains ``theta`` (2, 6): on ``scenario``, or averaged over the vmapped ``batch``."""
    kp, kd = jnp.exp(theta[0]), jnp.exp(theta[1])
    if batch is None:
        return tracking_cost(with_gains(scenario, kp, kd), adjoint=adjoint)
    return jnp.mean(jax.vmap(lambda s: tracking_cost(with_gains(s, kp, kd), adjoint=adjoint))(batch))


@eqx.filter_jit
def _step(theta, opt_state, learning_rate, optimizer, scenario: Scenario, batch: Scenario | None, adjoint):
    """One optimizer step on the log-gains: ``(theta, state, J before the step)``. ``optimizer`` None is Adam at
    ``learning_rate``, an array (one program for every rate, which the commands keep: ``_programs``); another
    optax transformation is a static argument (plain jit)."""
    import optax  # imported where it is used, so that ``import formation_jax`` and the other commands skip it

    J, g = jax.value_and_grad(_loss)(theta, scenario, batch, adjoint)
    opt = optax.adam(learning_rate) if optimizer is None else optimizer
    # optax mixes its int32 step count with floats; allow that under a strict-promotion config
    with jax.numpy_dtype_promotion("standard"):
        updates, opt_state = opt.update(g, opt_state, theta)
    return optax.apply_updates(theta, updates), opt_state, J


_step_cached = cached_program(_step, "tune.step")


@jax.jit
def _start(kp, kd):
    """The log-gains ``theta`` (2, 6) of ``kp``, ``kd`` and Adam's state before the first step (whatever its
    learning rate: a constant rate keeps no state of its own), as one kept program: op by op, each of its five
    operations would be lowered and looked up in the compilation cache by every ``tune`` command."""
    import optax

    theta = jnp.stack([jnp.log(kp), jnp.log(kd)])
    with jax.numpy_dtype_promotion("standard"):  # optax's int32 step count, as in _step
        return theta, optax.adam(0.0).init(theta)


_start_cached = cached_program(_start, "tune.start")
_gains_cached = cached_program(jax.jit(lambda theta: (jnp.exp(theta[0]), jnp.exp(theta[1]))), "tune.gains")


def _more_steps(adjoint, scenario: Scenario, err: Exception) -> DiscreteAdjoint:
    """``adjoint`` (None: :func:`tracking_cost`'s default) storing four times as many steps, at most the scenario's
    solver limit, if ``err`` says its differentiated solve ran out of stored steps; else ``err`` again."""
    current = default_adjoint() if adjoint is None else adjoint
    limit = int(scenario.simulation.max_steps)
    if not (isinstance(current, DiscreteAdjoint) and OUT_OF_STEPS in str(err) and current.max_steps is not None
            and current.max_steps < limit):
        raise err
    return DiscreteAdjoint(max_steps=min(4 * current.max_steps, limit))


def tune(scenario: Scenario, *, steps: int | None = None, learning_rate: float | None = None,
         optimizer: optax.GradientTransformation | None = None,
         dispersed: Callable[[Scenario, int], Scenario] | None = None, samples: int | None = None,
         progress: bool = True, callback: Callable[[int, float], None] | None = None, adjoint=None):
    """Tune the gains of ``scenario.control`` to minimise the tracking cost.

    Args:
        scenario: a scenario with a ``[control]`` section.
        steps, learning_rate, samples: default from the scenario's ``[tuning]`` section.
        optimizer: an optax transformation on the log-gains; default ``optax.adam(learning_rate)``.
        dispersed: optional ``(scenario, samples) -> batched scenario`` (leading sample axis) giving the
            dispersed scenarios averaged at each step; default: :func:`dispersed_scenarios` (the first
            ``samples`` Monte Carlo samples) when the scenario has a ``[montecarlo]`` section, else the
            nominal scenario only.
        progress: show a progress bar (tqdm).
        callback: called as ``callback(step, J)`` with the cost of the gains before each update.
        adjoint: passed to :func:`formation_jax.tracking_cost`; default its own, ``DiscreteAdjoint(max_steps=1024)``
            (or ``diffrax.RecursiveCheckpointAdjoint()``, whose memory does not grow with the steps). When a
            gradient's solve needs more steps than a ``DiscreteAdjoint`` stores, ``tune`` stores four times as
            many (at most the scenario's ``max_steps``; once per call), says so on the progress bar and takes the
            step again: one more compilation, the same result as starting with that many.

    Returns:
        ``(tuned_scenario, history)``: ``history`` holds J before each of the ``steps`` updates, then J of
        the returned gains (on the nominal scenario), ``steps + 1`` numbers.
    """
    _require_x64()
    if scenario.control is None:
        raise ValueError("tune needs a [control] section with kind = \"pd\" or \"passivity\"")
    cfg = scenario.tuning if scenario.tuning is not None else Tuning.default()
    steps = cfg.steps if steps is None else steps
    learning_rate = float(cfg.learning_rate) if learning_rate is None else learning_rate
    samples = cfg.samples if samples is None else samples
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    if dispersed is None and scenario.montecarlo is not None:
        dispersed = dispersed_scenarios
    batch = dispersed(scenario, samples) if (dispersed is not None and samples > 1) else None
    lr = np.asarray(learning_rate, dtype=np.float64)  # an argument of the step's program, not an operation

    def step(theta, opt_state):
        return _step_cached(theta, opt_state, lr, optimizer, scenario, batch, adjoint)

    theta, opt_state = _start_cached(scenario.control.kp, scenario.control.kd)
    if optimizer is not None:  # Adam's state is _start's
        with jax.numpy_dtype_promotion("standard"):
            opt_state = optimizer.init(theta)
    history = []
    it = range(steps)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(it, desc="tuning", unit="step")
        it = bar
    grown = False
    for k in it:
        try:
            new_theta, new_opt_state, J = step(theta, opt_state)
            J = float(J)
        except eqx.EquinoxRuntimeError as err:
            if grown:
                raise
            adjoint, grown = _more_steps(adjoint, scenario, err), True
            if bar is not None:
                bar.write(f"tune: the gradient's solve needs more steps; storing up to {adjoint.max_steps}")
            new_theta, new_opt_state, J = step(theta, opt_state)
            J = float(J)
        theta, opt_state = new_theta, new_opt_state
        history.append(J)
        if bar is not None:
            bar.set_postfix(J=f"{J:.6g}")
        if callback is not None:
            callback(k, J)
    tuned = with_gains(scenario, *_gains_cached(theta))
    history.append(float(tracking_cost_program(tuned)))
    return tuned, history
