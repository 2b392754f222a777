r"""The tracking cost of a controlled formation, integrated as an extra state of the same ODE.

$J = \frac1T\int_0^T \sum_{followers} \left(w_p|p - p_d|^2 + w_q|\epsilon_e|^2 + w_u|U|^2\right) dt$

with $q_e = \bar q_d * q_a$ and $U = [F_a; \Upsilon_a]$ the (limited) controller output. Integrating it
with the state makes J exact to the solver tolerance and differentiable by the same adjoint.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._control.base import attitude_error
from .._models.params import model_params
from .._models.relative.dynamics import FormationState, initial_state, leader_kinematics, state_derivative
from .._programs import cached_program
from .._scenario import Scenario, Tuning, _require_x64
from .._solve.adjoint import DiscreteAdjoint, final_state
from .._solve.integrate import integrate
from .._solve.ode import DEFAULT_SOLVER
from .._solve.simulate import RELATIVE_HOOKS

TRACKING_STEPS = 1024
"""The steps the default adjoint of :func:`tracking_cost` (and so of :func:`formation_jax.tune`) stores: about 8800 s
of the seed tuning scenario at rtol 1e-8. Its storage is written whole at every gradient; against the class default
of 4096 it makes one gradient there about a fifth cheaper (``benchmarks/README.md``)."""


def default_adjoint() -> DiscreteAdjoint:
    """The adjoint :func:`tracking_cost` differentiates with when given none: ``DiscreteAdjoint(max_steps=``
    :data:`TRACKING_STEPS` ``)`` (also what :func:`formation_jax.tune` grows from)."""
    return DiscreteAdjoint(max_steps=TRACKING_STEPS)


class CostWeights(eqx.Module):
    position: jnp.ndarray
    attitude: jnp.ndarray
    control: jnp.ndarray
    horizon_s: jnp.ndarray


def cost_weights(sc: Scenario) -> CostWeights:
    t = sc.tuning if sc.tuning is not None else Tuning.default()
    return CostWeights(t.weight_position, t.weight_attitude, t.weight_control, t.horizon_s)


def running_cost(y: FormationState, controller, F, tau, w: CostWeights):
    """The integrand of J (already divided by the horizon), given the controller's output ``F``, ``tau``."""
    e_p = y.p - controller.position_m
    eps = attitude_error(y.q, controller.attitude)[..., 1:]
    per = (w.position * jnp.sum(e_p**2, axis=-1) + w.attitude * jnp.sum(eps**2, axis=-1)
           + w.control * (jnp.sum(F**2, axis=-1) + jnp.sum(tau**2, axis=-1)))
    return jnp.sum(per) / w.horizon_s


def cost_vector_field(t, yc, args):
    """$f$ of the state augmented with the running cost: ``yc = (FormationState, J)``.

    The leader kinematics and the controller output are computed once and shared by the state derivative and
    the integrand (computing them for each would make reverse mode differentiate both copies)."""
    prm, controller, w = args
    y, _ = yc
    lk = leader_kinematics(y, prm)
    F, tau = controller(t, y, lk, prm)
    return state_derivative(y, prm, lk, F, tau), running_cost(y, controller, F, tau, w)


def tracking_cost(scenario: Scenario, *, solver=None, adjoint=None, max_steps=None, throw=True):
    """The tracking cost J of the scenario's controller over ``[tuning] horizon_s`` (a JAX scalar).

    Differentiable with respect to every floating-point leaf (gains included); weights and horizon from
    the scenario's ``[tuning]`` section (defaults when it has none).

    Args:
        scenario: a scenario with a ``[control]`` section.
        solver: a diffrax solver; default ``diffrax.Tsit5()``.
        adjoint: how ``jax.grad`` differentiates the solve: default ``formation_jax.DiscreteAdjoint(max_steps=1024)``
            (the transposed accepted steps; explicit Runge-Kutta solvers, reverse mode only; :data:`TRACKING_STEPS`
            steps, fewer than the class's default, since the storage costs time at every gradient and a tuning
            horizon is short: the seed scenario's 3000 s take 349), or any diffrax adjoint, e.g.
            ``diffrax.RecursiveCheckpointAdjoint()`` (memory independent of the steps) or ``diffrax.ForwardMode()``
            (for ``jax.jvp`` / ``jax.jacfwd``).
        max_steps: solver step limit; default ``scenario.simulation.max_steps``.
        throw: raise if the solve fails (e.g. runs out of steps).

    Raises:
        ValueError: the scenario has no controller (``[control] kind = "none"`` or no section).
    """
    _require_x64()
    if scenario.control is None:
        raise ValueError("tracking_cost needs a controller: the scenario has no [control] section (or kind = \"none\")")
    w = cost_weights(scenario)
    prm = model_params(scenario)
    y0 = (initial_state(scenario, prm), jnp.zeros_like(w.horizon_s))
    if scenario.flight is not None:
        return _flight_cost(scenario, prm, w, y0, solver=solver, adjoint=adjoint, max_steps=max_steps, throw=throw)
    args = (prm, scenario.control, w)
    if adjoint is None:
        adjoint = default_adjoint()
    if isinstance(adjoint, DiscreteAdjoint):
        sim = scenario.simulation
        _, J = final_state(cost_vector_field, DEFAULT_SOLVER() if solver is None else solver, y0, args,
                           w.horizon_s, rtol=sim.rtol, atol=sim.atol,
                           max_steps=sim.max_steps if max_steps is None else max_steps, adjoint=adjoint, throw=throw)
        return J
    sol = integrate(scenario, cost_vector_field, y0, args, t1=w.horizon_s, ts=None,
                    solver=solver, adjoint=adjoint, max_steps=max_steps, throw=throw, flatten=prm.leader)
    return sol.ys[1][-1]


def _flight_vector_field(t, yc, args):
    """:func:`cost_vector_field` in the flight-software loop: ``args = ((prm, weights, controller), inputs)``, the
    inputs those the loop applies (:class:`formation_jax._flight.loop.Held`), so the cost's control term is the
    force and torque that act (held, fired, the wheels')."""
    (prm, w, controller), inputs = args
    y, _ = yc
    lk = leader_kinematics(y, prm)
    F, tau = inputs(t, y, lk, prm)
    return state_derivative(y, prm, lk, F, tau), running_cost(y, controller, F, tau, w)


def _flight_view(yc, params):
    """The relative model's view (:data:`formation_jax._solve.simulate.RELATIVE_HOOKS`) of the state with its cost,
    ``params = (prm, weights, controller)``."""
    return RELATIVE_HOOKS[0](yc[0], params[0])


def _flight_kick(yc, dv_lvlh, params):
    return RELATIVE_HOOKS[1](yc[0], dv_lvlh, params[0]), yc[1]


def _flight_cost(scenario: Scenario, prm, w, y0, *, solver, adjoint, max_steps, throw):
    """J with the scenario's flight software in the loop (:mod:`formation_jax._flight.loop`), differentiated by
    diffrax's ``RecursiveCheckpointAdjoint`` where a :class:`DiscreteAdjoint` is asked for (or none), as
    :class:`DiscreteAdjoint` documents."""
    import diffrax

    if adjoint is None or isinstance(adjoint, DiscreteAdjoint):
        adjoint = diffrax.RecursiveCheckpointAdjoint()
    sol = integrate(scenario, _flight_vector_field, y0, ((prm, w, scenario.control), scenario.control),
                    t1=w.horizon_s, ts=None, solver=solver, adjoint=adjoint, max_steps=max_steps, throw=throw,
                    flatten=prm.leader, flight=(_flight_view, _flight_kick, lambda p: p[0]))
    return sol.ys[0][1][-1]


tracking_cost_program = cached_program(eqx.filter_jit(tracking_cost), "tracking_cost")
"""``tracking_cost(scenario)`` as one jitted program (with its defaults), kept by the commands (``_programs``)."""
