"""Integrate a scenario with diffrax: :func:`simulate`."""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp

from .._io.trajectory import Trajectory
from .._math.quaternion import quat_canonical
from .._models.params import absolute_params, model_params
from .._models.relative.dynamics import (
    FormationState,
    formation_vector_field,
    initial_state,
    leader_kinematics,
    leader_track,
)
from .._programs import cached_program
from .._scenario import Scenario, _require_x64

if TYPE_CHECKING:
    import diffrax

    from .adjoint import DiscreteAdjoint


@eqx.filter_jit
def _solve(sc: Scenario, solver, adjoint, progress_meter, throw, max_steps, inputs, dt0):
    # the solvers (and diffrax) imported here, where the solve is traced: a process that reads the traced program
    # back from the cache (formation_jax._programs) imports none of them
    from .._models.absolute.engine import solve_absolute
    from .._models.relative_eci.engine import solve_relative_eci
    from .closest_approach import trajectory_fields
    from .integrate import integrate, split_flight
    from .ode import output_times, result_code

    prm = model_params(sc)
    if inputs is None:
        inputs = sc.control  # closed loop when the scenario has a controller
    if sc.simulation.model != "relative":  # seed 000's absolute formation or seed 002's ECI form
        engine, p = ((solve_absolute, absolute_params(sc, prm)) if sc.simulation.model == "absolute"
                     else (solve_relative_eci, prm))
        return engine(sc, p, inputs, solver=solver, adjoint=adjoint, progress_meter=progress_meter,
                      max_steps=max_steps, throw=throw, dt0=dt0)
    sol = integrate(sc, formation_vector_field, initial_state(sc, prm), (prm, inputs), t1=sc.simulation.duration_s,
                    ts=output_times(sc), solver=solver, adjoint=adjoint, progress_meter=progress_meter,
                    max_steps=max_steps, throw=throw, dt0=dt0, flatten=prm.leader, separation=_relative_motion,
                    flight=RELATIVE_HOOKS)
    sol, flight = split_flight(sc, sol)
    ys: FormationState = sol.ys
    nu, r_l, v_l, omega_l, w_l = leader_track(sc, prm, ys)
    return Trajectory(
        t=sol.ts, p=ys.p, v=ys.v, q=quat_canonical(ys.q), w=ys.w, nu=nu, q_l=quat_canonical(ys.q_l), w_l=w_l,
        r_l=r_l, v_l=v_l, omega_l=omega_l, q_norm=jnp.linalg.norm(ys.q, axis=-1), stats=sol.stats,
        result=result_code(sol), **trajectory_fields(sol, sc.followers.count), **flight,
    )


_solve_cached = cached_program(_solve, "simulate")


def _relative_view(y: FormationState, prm):
    """What the relative model's vector field gives its ``inputs``: the state itself, its leader kinematics and
    the parameters (the flight software's view, :class:`formation_jax._flight.loop.Loop`)."""
    return y, leader_kinematics(y, prm), prm


def _relative_kick(y: FormationState, dv_lvlh, prm):
    """The state with each follower's velocity changed by ``dv_lvlh`` (an impulse: LVLH's own motion unchanged)."""
    return eqx.tree_at(lambda y: y.v, y, y.v + dv_lvlh)


RELATIVE_HOOKS = (_relative_view, _relative_kick, lambda prm: prm)
"""The relative model's hooks of the flight-software loop (:func:`formation_jax._solve.integrate.integrate`)."""


def _relative_motion(y: FormationState):
    """The followers' positions relative to the leader and their rates (LVLH, v = dp/dt seen there)."""
    return y.p, y.v


def simulate(scenario: Scenario, *, solver: diffrax.AbstractSolver | None = None,
             adjoint: diffrax.AbstractAdjoint | DiscreteAdjoint | None = None,
             progress_meter: diffrax.AbstractProgressMeter | None = None,
             max_steps: int | None = None, throw: bool = True, inputs=None,
             dt0: float | None = None) -> Trajectory:
    """Simulate a formation: integrate seed 002's 6DOF relative model for every follower at once.

    ``scenario.simulation.model`` picks the equations: ``"relative"`` (default, seed 002 eqs. 30-31 in LVLH),
    ``"absolute"`` (every spacecraft as a free rigid body in ECI, seed 000 eq. 64 in ``simulation.form``
    1 to 4, :mod:`formation_jax._models.absolute.engine`) or ``"relative-eci"`` (seed 002 Sec. 3.4,
    :mod:`formation_jax._models.relative_eci.engine`). All three report the same relative coordinates.

    jit-compiled (one compilation per scenario structure: follower count, modes and output count),
    differentiable with respect to every floating-point leaf of ``scenario``.

    Args:
        scenario: from :func:`formation_jax.load_scenario` (or built directly).
        solver: a diffrax solver; default ``diffrax.Tsit5()``.
        adjoint: how reverse mode differentiates the solve: default ``diffrax.RecursiveCheckpointAdjoint()``
            (``jax.grad``; memory independent of the steps; the closest approach differentiated too), or
            :class:`formation_jax.DiscreteAdjoint` (the transposed accepted steps, the outputs' cotangents brought
            in through the dense interpolation: the same gradient, faster to compile and to run, at any horizon
            in memory that does not grow with it; the closest approach is held fixed). Pass
            ``diffrax.ForwardMode()`` for ``jax.jvp`` / ``jax.jacfwd``.
        progress_meter: e.g. ``diffrax.TqdmProgressMeter()``; default none.
        max_steps: solver step limit; default ``scenario.simulation.max_steps``.
        throw: if True (default), failing to reach the end (for instance hitting ``max_steps``) raises
            an error; if False the result code is in ``Trajectory.result`` (used by batched runs).
        inputs: optional callable ``(t, y, leader_kinematics, model_params) -> (force_lvlh (n, 3),
            torque_fb (n, 3))`` adding follower inputs; default: the scenario's controller
            (``scenario.control``), if any.
        dt0: initial step; default chosen by diffrax.

    Returns:
        :class:`Trajectory`.

    Raises:
        RuntimeError: JAX is not in float64 mode.
        equinox.EquinoxRuntimeError: (with ``throw=True``) the solve failed, e.g. maximum steps.

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import formation_jax as fj
        >>> traj = fj.simulate(fj.load_scenario())   # the built-in seed scenario
        >>> traj.p.shape                              # (outputs, followers, 3)
        (126, 1, 3)
    """
    _require_x64()
    return _solve_cached(scenario, solver, adjoint, progress_meter, throw, max_steps, inputs, dt0)
