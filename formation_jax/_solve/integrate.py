"""Integrate a scenario's equations at its tolerances: :func:`integrate`, the dispatch every engine calls.

With a diffrax adjoint (the default ``RecursiveCheckpointAdjoint``, ``ForwardMode``, ...) it is the one diffrax
call (:func:`formation_jax._solve.ode.solve_ode`); with :class:`formation_jax.DiscreteAdjoint` the same solve, made
differentiable in reverse mode by the transposed Runge-Kutta steps (:mod:`formation_jax._solve.adjoint`).
"""

from __future__ import annotations

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jax.flatten_util import ravel_pytree

from .._scenario import Scenario
from .adjoint import DiscreteAdjoint, _tableau, saved_states
from .closest_approach import of_solution as closest_approach  # noqa: F401  (read by Monte Carlo)
from .closest_approach import stage_loop_for, wrap
from .ode import DEFAULT_SOLVER, solve_ode


def integrate(sc: Scenario, vector_field, y0, args, *, t1, ts, solver=None, adjoint=None, progress_meter=None,
              max_steps=None, throw=True, dt0=None, flatten: bool = False, separation=None,
              separation_linear: bool = True, flight=None) -> diffrax.Solution:
    """:func:`formation_jax._solve.ode.solve_ode` at the scenario's tolerances and step limit, saving at ``ts`` (or
    only at ``t1`` when ``ts`` is None); ``adjoint`` a diffrax adjoint or a :class:`DiscreteAdjoint` (then a
    :class:`formation_jax._solve.adjoint.SavedSolution` with the fields the engines read).

    ``flatten``: integrate the state as one flat array (``jax.flatten_util.ravel_pytree``) and hand the saved
    states back as the pytree. The engines ask for it with a perturbed leader, whose state mixes the leader's ECI
    position (~7e6 m) with the relative state: with that pytree state, the reverse-mode gradient through
    ``diffrax.RecursiveCheckpointAdjoint`` with ``SaveAt(ts=...)`` was measured to differ from forward mode (and
    from the same solve of the flat state) by up to 3e-7 relative, while the flat state agrees to 1e-15. The
    Keplerian states keep the pytree (their results stay bit for bit).

    ``separation(y) -> (positions (n, 3), their rates (n, 3))`` of the followers relative to the leader: track
    the closest approach of every pair in continuous time (:mod:`formation_jax._solve.closest_approach`; linear in
    the state when ``separation_linear``); read it with :func:`closest_approach`.

    ``flight = (view, kick, model)``: the engine's hooks of :class:`formation_jax._flight.loop.Loop`, to run the
    scenario's flight software (``sc.flight``) in the solve (:func:`_integrate_flight`); the solution's ``ys`` are
    then ``(states, FlightOutputs)``."""
    max_steps = sc.simulation.max_steps if max_steps is None else max_steps
    n = sc.followers.count
    if flight is not None and sc.flight is not None:
        return _integrate_flight(sc, vector_field, y0, args, flight, t1=t1, ts=ts, solver=solver, adjoint=adjoint,
                                 progress_meter=progress_meter, max_steps=max_steps, throw=throw, dt0=dt0,
                                 flatten=flatten, separation=separation, separation_linear=separation_linear)
    if isinstance(adjoint, DiscreteAdjoint):
        if ts is None:
            raise ValueError("DiscreteAdjoint with the final state only: use formation_jax._solve.adjoint.final_state")
        return saved_states(vector_field, solver, y0, args, t1, ts, rtol=sc.simulation.rtol,
                            atol=sc.simulation.atol, max_steps=max_steps, adjoint=adjoint, throw=throw,
                            progress_meter=progress_meter, dt0=dt0,
                            separation=None if separation is None else (separation, n, separation_linear))
    keep = separation is not None
    if flatten:  # one flat array state (see the docstring)
        z0, unravel = ravel_pytree(y0)

        def flat_field(t, z, args):
            return ravel_pytree(vector_field(t, unravel(z), args))[0]

        if keep:
            solver = wrap(solver, lambda z: separation(unravel(z)), n, linear=separation_linear, adjoint=adjoint)
        sol = solve_ode(flat_field, z0, args, t1=t1, saveat=_saveat(ts, keep), rtol=sc.simulation.rtol,
                        atol=sc.simulation.atol, max_steps=max_steps, solver=solver, adjoint=adjoint,
                        progress_meter=progress_meter, throw=throw, dt0=dt0)
        return eqx.tree_at(lambda s: s.ys, sol, jax.vmap(unravel)(sol.ys))
    if keep:
        solver = wrap(solver, separation, n, linear=separation_linear, adjoint=adjoint)
    return solve_ode(vector_field, y0, args, t1=t1, saveat=_saveat(ts, keep), rtol=sc.simulation.rtol,
                     atol=sc.simulation.atol, max_steps=max_steps, solver=solver, adjoint=adjoint,
                     progress_meter=progress_meter, throw=throw, dt0=dt0)


class FlightOutputs(eqx.Module):
    """What the flight software adds to a solve (``shared/spec/conventions.md``, "Flight software"): at the output
    times ``mass_kg``, ``delta_v_m_s`` (T, n) and ``wheel_speed_rad_s`` (T, n, W); at the ticks
    ``commanded_force_N`` (ticks, n, 3, LVLH: the controller's force) and ``thrust_on_time_s`` (ticks, n, J: what
    each thruster fired in the tick's window, clipped to the period, the propellant and the end of the run); the
    ticks' times ``tick_t_s`` (ticks,), and there the mass ``tick_mass_kg`` (ticks, n) and the wheel speeds
    ``tick_wheel_speed_rad_s`` (ticks, n, W), what the controller saw."""

    mass_kg: Any
    delta_v_m_s: Any
    wheel_speed_rad_s: Any
    commanded_force_N: Any
    thrust_on_time_s: Any
    tick_t_s: Any
    tick_mass_kg: Any
    tick_wheel_speed_rad_s: Any

    def trajectory_fields(self) -> dict:
        """These outputs as :class:`formation_jax.Trajectory`'s keyword arguments (the same names)."""
        return {k: getattr(self, k) for k in ("mass_kg", "delta_v_m_s", "wheel_speed_rad_s", "commanded_force_N",
                                              "thrust_on_time_s", "tick_t_s", "tick_mass_kg",
                                              "tick_wheel_speed_rad_s")}


def _integrate_flight(sc: Scenario, vector_field, y0, args, flight, *, t1, ts, solver, adjoint, progress_meter,
                      max_steps, throw, dt0, flatten, separation, separation_linear):
    """:func:`integrate` with the scenario's flight software in the loop (:mod:`formation_jax._flight.loop`)."""
    from .._flight.loop import EventClip, FlightSolver, Loop

    if isinstance(adjoint, DiscreteAdjoint):  # the loop's events live in diffrax's loop: its checkpointed adjoint
        _tableau(solver if solver is not None else DEFAULT_SOLVER())  # the same solvers as without the loop
        adjoint = diffrax.RecursiveCheckpointAdjoint()
    view, kick, model = flight
    fsw = sc.flight
    n = sc.followers.count
    unravel = None
    if flatten:  # one flat array state (see integrate's docstring), the hooks on the pytree
        y0, unravel = ravel_pytree(y0)
        field0 = vector_field

        def vector_field(t, z, a):
            return ravel_pytree(field0(t, unravel(z), a))[0]

        view0, kick0 = view, kick

        def view(z, p):
            return view0(unravel(z), p)

        def kick(z, dv, p):
            return ravel_pytree(kick0(unravel(z), dv, p))[0]

    loop = Loop(fsw, view, kick, model)
    dtype = jax.tree.leaves(y0)[0].dtype
    state0, _ = loop.process(jnp.zeros((), dtype), (y0, loop.initial_memory(n, dtype)), args)
    solver = FlightSolver(stage_loop_for(DEFAULT_SOLVER() if solver is None else solver, adjoint), loop)
    if separation is not None:
        plant = (lambda s: separation(unravel(s[0]))) if flatten else (lambda s: separation(s[0]))
        solver = wrap(solver, plant, n, linear=separation_linear, adjoint=adjoint)
    controller = EventClip(diffrax.PIDController(rtol=sc.simulation.rtol, atol=sc.simulation.atol,
                                                 norm=_plant_norm), loop)
    T = t1  # the end of this solve (the run's duration, or a tuning horizon)
    subs = [diffrax.SubSaveAt(t1=ts is None, ts=ts)]
    if fsw.sampled:
        P, L = fsw.period_s, fsw.latency_s
        tk = P * jnp.arange(fsw.num_ticks, dtype=dtype)
        subs += [diffrax.SubSaveAt(ts=jnp.minimum(tk + 0.5 * P, T), fn=lambda t, s, a: s[1].commanded),
                 diffrax.SubSaveAt(ts=jnp.minimum(tk + L + 0.5 * P, T),
                                   fn=lambda t, s, a: (s[1].pulse_end, s[1].window)),
                 diffrax.SubSaveAt(ts=jnp.minimum(tk, T), fn=lambda t, s, a: (s[1].spent, s[1].wheel_speed))]
    sol = solve_ode(loop.field(vector_field), state0, args, t1=t1,
                    saveat=diffrax.SaveAt(subs=subs, solver_state=separation is not None), rtol=sc.simulation.rtol,
                    atol=sc.simulation.atol, max_steps=max_steps, solver=solver, adjoint=adjoint,
                    progress_meter=progress_meter, throw=throw, dt0=dt0, stepsize_controller=controller)
    ys, m = sol.ys[0]
    if flatten:
        ys = jax.vmap(unravel)(ys)
    m_f = model(args[0]).m_f
    J = fsw.hardware.thrusters
    if fsw.sampled:
        commanded = sol.ys[1]
        pulse_end, window = sol.ys[2]
        fired = jnp.clip(jnp.minimum(pulse_end, T) - window[:, None, None], 0.0, None)
        on_time = jnp.where((tk + L < T)[:, None, None], fired, 0.0)
        tick_spent, tick_wheels = sol.ys[3]
    else:
        commanded = jnp.zeros((0, n, 3), dtype)
        on_time = jnp.zeros((0, n, J), dtype)
        tk, tick_spent = jnp.zeros((0,), dtype), jnp.zeros((0, n), dtype)
        tick_wheels = jnp.zeros((0, n, fsw.hardware.wheels), dtype)
    out = FlightOutputs(mass_kg=m_f - m.spent, delta_v_m_s=m.delta_v, wheel_speed_rad_s=m.wheel_speed,
                        commanded_force_N=commanded, thrust_on_time_s=on_time, tick_t_s=tk,
                        tick_mass_kg=m_f - tick_spent, tick_wheel_speed_rad_s=tick_wheels)
    return eqx.tree_at(lambda s: (s.ts, s.ys), sol, (sol.ts[0], (ys, out)))


def split_flight(sc: Scenario, sol):
    """``(sol, fields)``: a solve of :func:`integrate` with its engine's flight hooks, its ``ys`` the states alone,
    and the flight software's :class:`formation_jax.Trajectory` fields (``{}`` without ``sc.flight``)."""
    if sc.flight is None:
        return sol, {}
    states, out = sol.ys
    return eqx.tree_at(lambda s: s.ys, sol, states), out.trajectory_fields()


def _plant_norm(scaled_error):
    """The step-size controller's error norm over the plant's state alone (the loop's memory has no error)."""
    return optx.rms_norm(scaled_error[0])


def _saveat(ts, solver_state: bool) -> diffrax.SaveAt:
    return diffrax.SaveAt(t1=ts is None, ts=ts, solver_state=solver_state)
