"""Integrate a scenario's equations at its tolerances: :func:`integrate`, the dispatch every engine calls.

With a diffrax adjoint (the default ``RecursiveCheckpointAdjoint``, ``ForwardMode``, ...) it is the one diffrax
call (:func:`formation_jax._solve.ode.solve_ode`); with :class:`formation_jax.DiscreteAdjoint` the same solve, made
differentiable in reverse mode by the transposed Runge-Kutta steps (:mod:`formation_jax._solve.adjoint`).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
from jax.flatten_util import ravel_pytree

from .._scenario import Scenario
from .adjoint import DiscreteAdjoint, saved_states
from .closest_approach import of_solution as closest_approach  # noqa: F401  (read by Monte Carlo)
from .closest_approach import wrap
from .ode import solve_ode


def integrate(sc: Scenario, vector_field, y0, args, *, t1, ts, solver=None, adjoint=None, progress_meter=None,
              max_steps=None, throw=True, dt0=None, flatten: bool = False, separation=None,
              separation_linear: bool = True) -> diffrax.Solution:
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
    the state when ``separation_linear``); read it with :func:`closest_approach`."""
    max_steps = sc.simulation.max_steps if max_steps is None else max_steps
    n = sc.followers.count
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


def _saveat(ts, solver_state: bool) -> diffrax.SaveAt:
    return diffrax.SaveAt(t1=ts is None, ts=ts, solver_state=solver_state)
