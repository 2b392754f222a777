"""The one diffrax call of the package and the output grid, shared by every engine, the cost and the adjoint."""

from __future__ import annotations

import diffrax
import jax.numpy as jnp

from .._scenario import Scenario

DEFAULT_SOLVER = diffrax.Tsit5
"""Default solver class: Tsitouras' 5(4) Runge-Kutta. Measured on the seed scenario
(``benchmarks/throughput.py``) it is both faster and more accurate at equal tolerance than Dopri5 and Dopri8
on the CPU: diffrax's per-step overhead outweighs Dopri8's larger steps, and Dopri8's error estimate is looser."""


def output_times(sc: Scenario):
    """Output grid $0, \\Delta t, \\dots$ with ``num_outputs`` points (last one <= duration)."""
    n = sc.simulation.num_outputs
    ts = sc.simulation.output_step_s * jnp.arange(n, dtype=sc.simulation.output_step_s.dtype)
    return jnp.minimum(ts, sc.simulation.duration_s)


def step_size_controller(rtol, atol) -> diffrax.PIDController:
    """The step-size controller of every solve: diffrax's PID controller at ``rtol``/``atol`` (its default
    coefficients: an integral controller)."""
    return diffrax.PIDController(rtol=rtol, atol=atol)


def solve_ode(vector_field, y0, args, *, t1, saveat, rtol, atol, max_steps, solver=None, adjoint=None,
              progress_meter=None, throw=True, dt0=None, t0=None, stepsize_controller=None, solver_state=None,
              controller_state=None, made_jump=None) -> diffrax.Solution:
    """The one diffrax call of the package: ``vector_field`` from 0 (or ``t0``) to ``t1`` with a PID step-size
    controller at ``rtol``/``atol``, saving as ``saveat`` says. Defaults as in :func:`simulate`. ``solver_state``,
    ``controller_state`` and ``made_jump``: continue an earlier solve that stopped at ``t0`` (diffrax's own
    continuation, used by the segmented :class:`formation_jax.DiscreteAdjoint`)."""
    return diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        DEFAULT_SOLVER() if solver is None else solver,
        t0=jnp.zeros_like(t1) if t0 is None else t0,
        t1=t1,
        dt0=dt0,
        y0=y0,
        args=args,
        saveat=saveat,
        stepsize_controller=step_size_controller(rtol, atol) if stepsize_controller is None else stepsize_controller,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        max_steps=max_steps,
        progress_meter=diffrax.NoProgressMeter() if progress_meter is None else progress_meter,
        throw=throw,
        solver_state=solver_state,
        controller_state=controller_state,
        made_jump=made_jump,
    )


def result_code(sol: diffrax.Solution):
    """The solve's ``diffrax.RESULTS`` code as an integer array (0: success), the form ``Trajectory.result`` and
    Monte Carlo's ``status`` keep. diffrax exposes the code only as the enumeration item's ``_value``: this is
    the one place that reads it."""
    return sol.result._value


MAX_STEPS_REACHED = int(diffrax.RESULTS.max_steps_reached._value)
"""The :func:`result_code` of a solve that stopped at its step limit."""
