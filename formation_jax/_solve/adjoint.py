r"""The discrete adjoint of an explicit Runge-Kutta solve over its accepted steps: :class:`DiscreteAdjoint`.

diffrax's default ``RecursiveCheckpointAdjoint`` differentiates the whole solver loop: every step, rejected
ones included, is recomputed from checkpoints and its stage loop is recomputed once more to be transposed. For
the short, cheap steps of a formation solve that bookkeeping is a large part of the cost of a gradient
(``benchmarks/gradients.py``).

:class:`DiscreteAdjoint` computes the same gradient (the derivative of the discrete solution with the step sizes
held fixed, which is what diffrax's adjoints compute too) in two passes:

1. *forward*: diffrax's solve, unchanged, keeping its dense output (``SaveAt(dense=True)``): for every accepted
   step $k$ its start $t_k$ ($t_0 < t_1 < \dots < t_n = T$), its state $y_k$ and its stage increments $h k_i$;
2. *backward*: for $k = n-1, \dots, 0$, the transpose of the Runge-Kutta step
   $y_{k+1} = y_k + h \sum_i b_i k_i$, $k_i = f(t_k + c_i h, y_k + h \sum_{j<i} a_{ij} k_j)$, $h = t_{k+1} - t_k$:
   the stage inputs $y_k + h \sum_j a_{ij} k_j$ come from the stored increments (no stage is evaluated again),
   then with $\bar k_i = h b_i \bar y_{k+1} + h \sum_{j>i} a_{ji} \bar u_j$ and
   $\bar u_i = (\partial f / \partial y)^T \bar k_i$ taken from stage $s$ down to 1,
   $\bar y_k = \bar y_{k+1} + \sum_i \bar u_i$ and $\bar\theta \mathrel{+}= \sum_i (\partial f/\partial\theta)^T
   \bar k_i$.

The tableau ($a$, $b$, $c$) is the diffrax solver's own (``solver.tableau``), so the backward pass transposes exactly
the steps the forward pass took; rejected steps cost nothing. Cotangents are computed only for the inputs being
differentiated (``jax.grad`` with respect to the gains does not pay for the model parameters). Reverse mode only:
``jax.jvp`` / ``jax.jacfwd`` need ``diffrax.ForwardMode()``.

Memory, two modes:

- *segmented* (the default, ``DiscreteAdjoint()``): the forward solve runs in segments of ``segment_steps`` steps
  (accepted and rejected), each one diffrax's continuation of the last (its solver state, the step-size
  controller's state and the step it proposed next, so the steps are those of one solve), with a checkpoint of that
  state at each segment's start; the outputs at the output times are evaluated in each segment's dense output, from
  the step that holds each one, as ``SaveAt(ts)`` does. The backward pass transposes the last segment from the dense
  output the forward pass kept, then recomputes each earlier segment's dense output from its checkpoint (one more
  forward pass over all but the last segment) and transposes it. Memory: one segment's dense output plus one
  checkpoint per segment (``ceil(max_steps / segment_steps)`` of them, a state each), whatever the horizon; any
  solve the forward simulation finishes within its ``max_steps`` is differentiated.
- *stored* (``DiscreteAdjoint(max_steps=N)``): the dense output of up to ``N`` steps, allocated whole, no
  recomputation; a longer solve raises an error that names the limit.
"""

from __future__ import annotations

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .._math.linalg import reverse_mode_tangents
from .closest_approach import of_solution, wrap
from .ode import DEFAULT_SOLVER, MAX_STEPS_REACHED, solve_ode, step_size_controller

SEGMENT_STEPS = 512
"""Steps per segment of the default, segmented :class:`DiscreteAdjoint` (``max_steps=None``): the dense output of
one segment is stored at a time. Measured: ``benchmarks/adjoint_horizon.py``."""

OUT_OF_STEPS = "DiscreteAdjoint: the differentiated solve did not finish within"
"""The start of the error a differentiated solve raises when it needs more steps than it can store (what
:func:`formation_jax.tune` looks for to store more)."""


class DiscreteAdjoint(diffrax.AbstractAdjoint):
    """Reverse-mode gradients of a solve by the transposed Runge-Kutta steps of its accepted steps.

    Pass it as ``adjoint=`` to :func:`formation_jax.tracking_cost` (the default there and in
    :func:`formation_jax.tune`) or to :func:`formation_jax.simulate` (every model; the states at the output times
    are diffrax's own dense interpolation of the step that saved them, so the backward pass brings each output's
    cotangent in through that interpolation's VJP, the FSAL stage included). The gradient equals diffrax's
    ``RecursiveCheckpointAdjoint`` gradient to rounding
    (8e-13 on the gains of the seed tuning scenario; the tests check it against ``diffrax.ForwardMode``). There a
    gradient with respect to the gains costs fewer forward simulations than with ``RecursiveCheckpointAdjoint``,
    which recomputes every step, rejected ones included (the measured ratios: ``benchmarks/README.md``).

    Args:
        max_steps: None (default): the segmented mode (module docstring), which differentiates any solve that
            finishes within the solve's own step limit (``simulation.max_steps``) in memory that does not grow with
            the horizon. An integer: the stored mode, the dense output of that many steps (and the solve's step
            limit, accepted and rejected steps together, while differentiated), allocated and written whole at every
            gradient, so it costs time in proportion: on the seed tuning scenario (349 steps at its 3000 s horizon)
            4096 made a gradient about a fifth slower than 1024, which is why :func:`formation_jax.tracking_cost`
            and :func:`formation_jax.tune` store 1024 by default (``benchmarks/README.md``). A differentiated solve
            that needs more steps raises an error saying so (:func:`formation_jax.tune` raises the limit itself,
            four times over, at most to the scenario's ``max_steps``).
        segment_steps: steps per segment in the segmented mode (default :data:`SEGMENT_STEPS`): the dense output of
            one segment is held at a time; a solve of at most this many steps is never recomputed.

    With flight software in the loop (``Scenario.flight``: sampled control, thrusters, wheels, manoeuvres) the
    solve's steps end at events that depend on the state and the state jumps there; its gradient is then
    diffrax's ``RecursiveCheckpointAdjoint``'s (the same derivative of the discrete solution, the events included),
    taken in its place.

    Only explicit Runge-Kutta solvers (diffrax's ``AbstractERK``: ``Tsit5``, ``Dopri5``, ``Dopri8``, ...) and
    reverse mode.
    """

    max_steps: int | None = eqx.field(static=True, default=None)
    segment_steps: int = eqx.field(static=True, default=SEGMENT_STEPS)

    def loop(self, **kwargs):
        """A ``diffrax.AbstractAdjoint``, dispatched by the package: its forward pass is diffrax's own solve and its
        backward pass the package's (module docstring), wrapped around the whole solve rather than inside diffrax's
        loop. Given to ``diffrax.diffeqsolve`` directly it refuses, with where to pass it instead."""
        raise NotImplementedError(
            "formation_jax.DiscreteAdjoint is applied by formation-jax around the whole solve: pass it to "
            "fj.simulate(..., adjoint=...), fj.tracking_cost or fj.tune (every model, also under jax.vmap), not to "
            "diffrax.diffeqsolve; for a solve of your own use formation_jax._solve.adjoint.saved_states or "
            "final_state")

    def __check_init__(self):
        for name in ("max_steps", "segment_steps"):
            value = getattr(self, name)
            if value is None and name == "max_steps":
                continue
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"DiscreteAdjoint({name}=...) must be a positive integer"
                                 f"{' or None' if name == 'max_steps' else ''}, got {value!r}")


def _tableau(solver, *, all_stages: bool = False):
    if not isinstance(solver, diffrax.AbstractERK):
        raise ValueError(f"DiscreteAdjoint needs an explicit Runge-Kutta solver (diffrax.AbstractERK, e.g. "
                         f"diffrax.Tsit5()), got {type(solver).__name__}")
    tab = solver.tableau
    b = np.asarray(tab.b_sol, dtype=np.float64)
    s = len(b)
    a = np.zeros((s, s))
    for i, row in enumerate(tab.a_lower):
        a[i + 1, : len(row)] = row
    c = np.concatenate([[0.0], np.asarray(tab.c, dtype=np.float64)])
    if all_stages:  # outputs between step ends: the dense interpolation uses every stage, FSAL included
        return a, b, c
    # trailing stages with b_i = 0 (the FSAL stage of Tsit5, Dopri5) do not enter y_{k+1}
    last = int(np.max(np.nonzero(b)[0])) + 1
    return a[:last, :last], b[:last], c[:last]


def _stage_sums(tab, z, zbar):
    r"""Per stage $i$ of the tableau, the two sums of the transposed step as functions for ``lax.switch``:
    the stage input $z + \sum_{j<i} a_{ij}\,dz_j$ of the stored increments ``dz`` and the cotangent sum
    $b_i \bar z + \sum_{j>i} a_{ji} \bar u_j$ of the later stages' ``U``, each with its nonzero terms only (static
    coefficients: less time per gradient than the full rows picked by the stage index, at the same compile time;
    ``benchmarks/README.md``)."""
    a, b, _ = tab
    s = len(b)

    def stage_input(i):
        terms = [(float(a[i, j]), j) for j in range(i) if a[i, j] != 0.0]

        def fn(dz):
            acc = z
            for w, j in terms:
                acc = acc + w * dz[j]
            return acc

        return fn

    def stage_cotangent(i):
        terms = [(float(a[j, i]), j) for j in range(i + 1, s) if a[j, i] != 0.0]

        def fn(U):
            acc = float(b[i]) * zbar
            for w, j in terms:
                acc = acc + w * U[j]
            return acc

        return fn

    return [stage_input(i) for i in range(s)], [stage_cotangent(i) for i in range(s)]


def _step_transpose(f, tab, t, z, h, dz, theta, zbar, thbar, with_h: bool, dzbar=None):
    r"""$(\bar y_k, \bar\theta + $ ``thbar``$, \bar h)$ of one Runge-Kutta step $y_{k+1}(y_k, \theta, h)$ for the
    cotangent ``zbar`` of $y_{k+1}$ ($\bar h$ only when ``with_h``, else 0), given the step's stage increments
    ``dz`` $= h k_i$ (diffrax's dense output of the forward solve, so no stage is evaluated again to find them).
    ``dzbar``: a cotangent of the stage increments themselves (outputs interpolated inside the step), or None.

    One ``fori_loop`` over the stages, transposed: one copy of the vector field's VJP in the program, its stage's
    sums chosen by ``lax.switch`` (:func:`_stage_sums`). The straight-line stages were measured 14 % faster per step
    but ten times slower to compile (80 s against 8 s)."""
    s = len(tab[1])
    b, c = (jnp.asarray(x, dtype=z.dtype) for x in tab[1:])
    dz = dz[:s]
    stage_input, stage_cotangent = _stage_sums(tab, z, zbar)
    hbar = jnp.vdot(b @ dz, zbar) / h if with_h else jnp.zeros_like(h)
    if dzbar is not None:
        dzbar = dzbar[:s]
        if with_h:  # dz_i = h k_i
            hbar = hbar + jnp.vdot(dzbar, dz) / h

    def backward(k, carry):
        U, zb, thb, hbar = carry
        i = s - 1 - k
        Zi = jax.lax.switch(i, stage_input, dz)  # the stage input
        # kbar_i = h (b_i ybar_{k+1} + sum_{j>i} a_ji ubar_j): the rows of U the later stages wrote
        kbar = h * jax.lax.switch(i, stage_cotangent, U)
        if dzbar is not None:
            kbar = kbar + h * dzbar[i]
        with reverse_mode_tangents():  # the vector field's VJP, traced with the rules written for reverse mode
            if with_h:
                _, pull = jax.vjp(lambda Zi, th, ti: f(ti, Zi, th), Zi, theta, t + c[i] * h)
                ub, th_i, t_i = pull(kbar)
                hbar = hbar + jnp.vdot(Zi - z, ub) / h + c[i] * t_i
            else:
                _, pull = jax.vjp(lambda Zi, th: f(t + c[i] * h, Zi, th), Zi, theta)
                ub, th_i = pull(kbar)
        return U.at[i].set(ub), zb + ub, jax.tree.map(jnp.add, thb, th_i), hbar

    U0 = jnp.zeros((s, z.shape[0]), z.dtype)
    _, zb, thb, hbar = jax.lax.fori_loop(0, s, backward, (U0, zbar, thbar, hbar))
    return zb, thb, hbar


def _dense_solve(vector_field, y0, args, t1, saveat, solver, rtol, atol, max_steps, throw, progress_meter=None,
                 dt0=None):
    """The forward pass of every :class:`DiscreteAdjoint` solve: diffrax's solve of the flattened state, saving as
    ``saveat`` says (with ``dense=True``: per accepted step its start, state and stage increments), at most
    ``min(max_steps)`` steps. Returns the solution, the unflattening function and the accepted step count (with
    ``throw``, an error if the solve did not finish within the steps it can store)."""
    z0, unravel = ravel_pytree(y0)

    def f(t, z, a):
        return ravel_pytree(vector_field(t, unravel(z), a))[0]

    cap = min(max_steps[:2])  # never more steps than the solve itself may take
    sol = solve_ode(f, z0, args, t1=t1, saveat=saveat, rtol=rtol, atol=atol, max_steps=cap, solver=solver,
                    throw=False, progress_meter=progress_meter, dt0=dt0)
    n = sol.stats["num_accepted_steps"]
    if throw:
        n = eqx.error_if(n, sol.result != diffrax.RESULTS.successful,
                         f"{OUT_OF_STEPS} {cap} steps (or failed); DiscreteAdjoint(max_steps={max_steps[1]}) stores "
                         f"at most that many, the solve may take {max_steps[0]}: raise the smaller one")
        # with EQX_ON_ERROR=nan the check returns the integer's largest value: keep the backward loop bounded
        n = jnp.minimum(n, cap)
    return sol, unravel, n


def _flat_field(vector_field, unravel, args, p_args):
    """The vector field on the flattened state as a function of the differentiated part ``theta`` of ``args``
    (what the backward passes pull cotangents through), and ``theta``."""
    theta, rest = eqx.partition(args, p_args)

    def f(t, z, th):
        return ravel_pytree(vector_field(t, unravel(z), eqx.combine(th, rest)))[0]

    return f, theta


@eqx.filter_custom_vjp
def _final_state(vjp_arg, vector_field, solver, rtol, atol, max_steps, throw):
    """$y(t_1)$ of ``vector_field`` from $t = 0$; ``vjp_arg = (y0, args, t1)``. ``max_steps = (limit of the
    solve when not differentiated, steps stored when differentiated)``."""
    y0, args, t1 = vjp_arg
    sol = solve_ode(vector_field, y0, args, t1=t1, saveat=diffrax.SaveAt(t1=True), rtol=rtol, atol=atol,
                    max_steps=max_steps[0], solver=solver, throw=throw)
    return jax.tree.map(lambda x: x[-1], sol.ys)


@_final_state.def_fwd
def _final_state_fwd(perturbed, vjp_arg, vector_field, solver, rtol, atol, max_steps, throw):
    y0, args, t1 = vjp_arg
    sol, unravel, n = _dense_solve(vector_field, y0, args, t1, diffrax.SaveAt(t1=True, dense=True), solver, rtol,
                                   atol, max_steps, throw)
    dense = sol.interpolation  # per accepted step k: its start t_k, state y_k and stage increments h k_i
    return unravel(sol.ys[-1]), (dense.ts, dense.infos["y0"], dense.infos["k"], n)


@_final_state.def_bwd
def _final_state_bwd(residuals, ybar, perturbed, vjp_arg, vector_field, solver, rtol, atol, max_steps, throw):
    ts, zs, dzs, n = residuals
    y0, args, t1 = vjp_arg
    p_y0, p_args, p_t1 = perturbed
    _, unravel = ravel_pytree(y0)
    # symbolic-zero cotangents (None) become zeros; None nodes of the state itself (an unused field) stay None
    ybar = jax.tree.map(lambda y, g: None if y is None else (jnp.zeros_like(y) if g is None else g), y0, ybar,
                        is_leaf=lambda x: x is None)
    zbar = ravel_pytree(ybar)[0]
    f, theta = _flat_field(vector_field, unravel, args, p_args)
    tab = _tableau(solver)
    with_h = bool(p_t1)
    theta0 = jax.tree.map(jnp.zeros_like, theta)

    def body(carry):
        k, zb, thb, t1b = carry
        k = k - 1
        zb, thb, hb = _step_transpose(f, tab, ts[k], zs[k], ts[k + 1] - ts[k], dzs[k], theta, zb, thb, with_h)
        if with_h:  # only the last step's h = t1 - t_{n-1} depends on t1
            t1b = t1b + jnp.where(k == n - 1, hb, 0.0)
        return k, zb, thb, t1b

    _, zb, thb, t1b = jax.lax.while_loop(lambda c: c[0] > 0, body, (n, zbar, theta0, jnp.zeros_like(t1)))
    y0bar = jax.tree.map(lambda g, p: g if p else None, unravel(zb), p_y0)
    return y0bar, thb, (t1b if p_t1 else None)


def final_state(vector_field, solver, y0, args, t1, *, rtol, atol, max_steps: int, adjoint: DiscreteAdjoint,
                throw=True):
    """$y(t_1)$ of $\\dot y = f(t, y, \\mathrm{args})$, $y(0) = y_0$ (diffrax, ``PIDController(rtol, atol)``, at
    most ``max_steps`` steps), differentiable in reverse mode by :class:`DiscreteAdjoint` with respect to ``y0``,
    the floating-point leaves of ``args`` and ``t1``."""
    _tableau(solver)  # refuse other solvers before tracing the solve
    if adjoint.max_steps is None:  # segmented: the state at the one output time t1
        sol = saved_states(vector_field, solver, y0, args, t1, jnp.reshape(t1, (1,)), rtol=rtol, atol=atol,
                           max_steps=max_steps, adjoint=adjoint, throw=throw)
        return jax.tree.map(lambda x: x[-1], sol.ys)
    return _final_state((y0, args, t1), vector_field, solver, rtol, atol, (max_steps, adjoint.max_steps), throw)


# ----------------------------------------------------------------------------------------------
# The states at output times (simulate's SaveAt(ts)): the same transposed steps, with the outputs' cotangents
# brought in through diffrax's own dense interpolation of the step that saved them


class SavedSolution(eqx.Module):
    """What the engines read of a ``diffrax.Solution``: the output times, the states there, the statistics and
    the result (a ``diffrax.RESULTS`` item)."""

    ts: Any
    ys: Any
    stats: dict
    result: Any
    solver_state: Any = None


def _counts(stats: dict) -> dict:
    """The solve's step counts (arrays), without the static ``max_steps``, which differs between the two passes."""
    return {k: v for k, v in stats.items() if k != "max_steps"}


def _tracking(solver, separation, unravel=None):
    """``solver`` wrapped to track the closest approach (``separation = (fn, n, linear)`` or None: unwrapped);
    ``unravel``: the solve sees the flattened state."""
    if separation is None:
        return solver
    fn, n, linear = separation
    return wrap(solver, fn if unravel is None else (lambda z: fn(unravel(z))), n, linear=linear)


def _closest(sol, separation):
    return None if separation is None else of_solution(sol)


@eqx.filter_custom_vjp
def _saved(vjp_arg, vector_field, solver, rtol, atol, max_steps, throw, progress_meter, dt0, separation):
    """States at ``ts`` of ``vector_field`` from $t = 0$ to ``t1``; ``vjp_arg = (y0, args, t1, ts)``; with
    ``separation``, also the closest approach (not differentiated: its cotangent is dropped)."""
    y0, args, t1, ts = vjp_arg
    sol = solve_ode(vector_field, y0, args, t1=t1, saveat=diffrax.SaveAt(ts=ts, solver_state=separation is not None),
                    rtol=rtol, atol=atol, max_steps=max_steps[0], solver=_tracking(solver, separation), throw=throw,
                    progress_meter=progress_meter, dt0=dt0)
    return sol.ys, _counts(sol.stats), sol.result, _closest(sol, separation)


@_saved.def_fwd
def _saved_fwd(perturbed, vjp_arg, vector_field, solver, rtol, atol, max_steps, throw, progress_meter, dt0,
               separation):
    y0, args, t1, ts = vjp_arg
    _, unravel0 = ravel_pytree(y0)
    if max_steps[1] is None:  # the default: segments of segment_steps steps, checkpointed (_segmented_fwd)
        return _segmented_fwd(vector_field, y0, args, t1, ts, _tracking(solver, separation, unravel0), rtol, atol,
                              max_steps, throw, dt0, separation)
    saveat = diffrax.SaveAt(ts=ts, dense=True, solver_state=separation is not None)
    sol, unravel, n = _dense_solve(vector_field, y0, args, t1, saveat, _tracking(solver, separation, unravel0),
                                   rtol, atol, max_steps, throw, progress_meter, dt0)
    dense = sol.interpolation
    out = (jax.vmap(unravel)(sol.ys), _counts(sol.stats), sol.result, _closest(sol, separation))
    return out, (dense.ts, dense.infos, n)


def _transpose_steps(f, solver, tab, theta, ts, Zbar, step_ts, infos, n, first, last, with_h, carry):
    """The transposed accepted steps ``n - 1, ..., 0`` of one stretch of the solve (its dense output ``step_ts``,
    ``infos``), the outputs each step saved brought in through its interpolation. ``first``/``last``: whether the
    stretch holds the solve's first / last step (the output at $t_0$; the step ending at $t_1$). ``carry = (j,
    \bar z, \bar\theta, \bar t_1, \bar{ts})``, ``j`` the latest output not yet brought in."""

    def interpolate(tk, tk1, info, tau):  # the step's own local interpolation, as diffrax saved the output
        return solver.interpolation_cls(t0=tk, t1=tk1, **info).evaluate(tau)

    def step(c):
        k, j, zb, thb, t1b, tsb = c
        k = k - 1
        tk, tk1 = step_ts[k], step_ts[k + 1]
        info = jax.tree.map(lambda x: x[k], infos)
        first_step = first & (k == 0)

        # the outputs this step saved: tau_j in (t_k, t_{k+1}] (and tau = t_0 in the first step), latest first
        def take(c):
            return (c[0] >= 0) & (first_step | (ts[jnp.maximum(c[0], 0)] > tk))

        def output(c):
            j, ib, tk1b, tsb = c
            _, pull = jax.vjp(lambda inf, e, tau: interpolate(tk, e, inf, tau), info, tk1, ts[j])
            ib_j, e_b, tau_b = pull(Zbar[j])
            return j - 1, jax.tree.map(jnp.add, ib, ib_j), tk1b + e_b, tsb.at[j].add(tau_b)

        ib0 = jax.tree.map(jnp.zeros_like, info)
        j, ib, tk1b, tsb = jax.lax.while_loop(take, output, (j, ib0, jnp.zeros_like(tk1), tsb))
        zb1 = zb + ib["y1"]  # the cotangent of y_{k+1}: from the later steps and from this step's outputs
        zb, thb, hb = _step_transpose(f, tab, tk, info["y0"], tk1 - tk, info["k"], theta, zb1, thb, with_h,
                                      dzbar=ib["k"])
        zb = zb + ib["y0"]
        if with_h:  # only the last step ends at t1 (the step sizes are held fixed, as in diffrax's adjoints)
            t1b = t1b + jnp.where(last & (k == n - 1), hb + tk1b, 0.0)
        return k, j, zb, thb, t1b, tsb

    out = jax.lax.while_loop(lambda c: c[0] > 0, step, (n,) + tuple(carry))
    return out[1:]


@_saved.def_bwd
def _saved_bwd(residuals, cot, perturbed, vjp_arg, vector_field, solver, rtol, atol, max_steps, throw,
               progress_meter, dt0, separation):
    y0, args, t1, ts = vjp_arg
    p_y0, p_args, p_t1, p_ts = perturbed
    z0, unravel = ravel_pytree(y0)
    T = ts.shape[0]
    ybar = jax.tree.map(
        lambda y, g: None if y is None else (jnp.zeros((T,) + jnp.shape(y), jnp.result_type(y)) if g is None else g),
        y0, cot[0], is_leaf=lambda x: x is None)
    Zbar = jax.vmap(lambda yb: ravel_pytree(yb)[0])(ybar)  # (T, d)
    f, theta = _flat_field(vector_field, unravel, args, p_args)
    tab = _tableau(solver, all_stages=True)
    with_h = bool(p_t1)
    theta0 = jax.tree.map(jnp.zeros_like, theta)
    carry = (jnp.asarray(T - 1), jnp.zeros_like(z0), theta0, jnp.zeros_like(t1), jnp.zeros_like(ts))
    if max_steps[1] is None:  # segment by segment, each recomputed from its checkpoint, the last first
        checkpoints, segments, (last_ts, last_infos, last_n) = residuals
        plain = _flat_solve_field(vector_field, unravel)
        segment_steps = max_steps[2]
        carry = _transpose_steps(f, solver, tab, theta, ts, Zbar, last_ts, last_infos, last_n, segments == 1, True,
                                 with_h, carry)

        def segment(c):
            c, carry = c
            c = c - 1
            start = jax.tree.map(lambda x: x[c], checkpoints)
            sol, _ = _segment(plain, solver, rtol, atol, segment_steps, t1, args, start, dense=True)
            dense = sol.interpolation
            carry = _transpose_steps(f, solver, tab, theta, ts, Zbar, dense.ts, dense.infos,
                                     sol.stats["num_accepted_steps"], c == 0, False, with_h, carry)
            return c, carry

        _, carry = jax.lax.while_loop(lambda c: c[0] > 0, segment, (segments - 1, carry))
    else:
        step_ts, infos, n = residuals
        carry = _transpose_steps(f, solver, tab, theta, ts, Zbar, step_ts, infos, n, True, True, with_h, carry)
    _, zb, thb, t1b, tsb = carry
    y0bar = jax.tree.map(lambda g, p: g if p else None, unravel(zb), p_y0)
    return y0bar, thb, (t1b if p_t1 else None), (tsb if p_ts else None)


# ----------------------------------------------------------------------------------------------
# The segmented forward pass (DiscreteAdjoint(max_steps=None), the default): diffrax's solve in segments of
# segment_steps steps, each continuing the last (its solver state, step-size controller state and next step), with
# a checkpoint at each segment's start; the backward pass recomputes one segment's dense output at a time.


class _Continuing(diffrax.AbstractStepSizeController):
    """``inner`` (the PID controller) that also keeps, in its state, the end of the step it proposes next, as
    diffrax will take it (clipped to $t_1$ within 100 ulp, as diffrax's loop does): what a solve stopped at its step
    limit continues from."""

    inner: Any
    t1: Any
    t1_floor: Any

    def wrap(self, direction):
        return _Continuing(self.inner.wrap(direction), self.t1, self.t1_floor)

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        tnext, state = self.inner.init(terms, t0, t1, y0, dt0, args, func, error_order)
        return tnext, (state, jnp.minimum(tnext, t1))

    def adapt_step_size(self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state):
        keep, tprev, tnext, jump, state, result = self.inner.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state[0])
        tprev_c = jnp.minimum(tprev, self.t1)  # diffrax's _clip_to_end
        tclip = jnp.where(keep, self.t1, tprev_c + 0.5 * (self.t1 - tprev_c))
        return keep, tprev, tnext, jump, (state, jnp.where(tnext > self.t1_floor, tclip, tnext)), result


def _controller(rtol, atol, t1):
    floor = t1
    for _ in range(100):  # t1 - 100 ulp, as diffrax computes it
        floor = jnp.nextafter(floor, jnp.asarray(-jnp.inf, floor.dtype))
    return _Continuing(step_size_controller(rtol, atol), t1, floor)


def _flat_solve_field(vector_field, unravel):
    def f(t, z, a):
        return ravel_pytree(vector_field(t, unravel(z), a))[0]

    return f


def _segment(f, solver, rtol, atol, steps, t1, args, start, *, dense):
    """At most ``steps`` steps of the solve from ``start = (t, z, solver state, controller state, made_jump,
    next step's end)``; returns the solution and the state it stopped in (the same form)."""
    t, z, ss, cs, mj, tnext = start
    # t + (tnext - t) is tnext exactly where the step is no longer than t (Sterbenz), and from t = 0; at t1, any
    # dt0 past it is clipped to t1 exactly
    dt0 = jnp.where(tnext >= t1, 2.0 * (t1 - t), tnext - t)
    saveat = diffrax.SaveAt(t1=True, dense=dense, solver_state=True, controller_state=True, made_jump=True)
    sol = solve_ode(f, z, args, t0=t, t1=t1, dt0=dt0, saveat=saveat, rtol=rtol, atol=atol, max_steps=steps,
                    solver=solver, throw=False, stepsize_controller=_controller(rtol, atol, t1), solver_state=ss,
                    controller_state=cs, made_jump=mj)
    end = (sol.ts[-1], sol.ys[-1], sol.solver_state, sol.controller_state, sol.made_jump, sol.controller_state[1])
    return sol, end


def _segmented_fwd(vector_field, y0, args, t1, ts, solver, rtol, atol, max_steps, throw, dt0, separation):
    """The forward pass of the segmented adjoint: segments of ``max_steps[2]`` steps (accepted and rejected), at
    most ``ceil(max_steps[0] / max_steps[2])`` of them; the outputs at ``ts`` evaluated in each segment's dense
    output (each from the step that holds it, as diffrax's ``SaveAt(ts)``); a checkpoint at every segment's start
    (the time, the state, the solver's and the controller's states) for the backward pass, which recomputes the
    segments with the wrapped solver alone (the closest-approach tracking changes no step)."""
    z0, unravel = ravel_pytree(y0)
    f = _flat_solve_field(vector_field, unravel)
    cap, _, steps = max_steps
    segments = -(-cap // steps)
    t0 = jnp.zeros_like(t1)
    # the terms as diffeqsolve hands them to the controller and the solver (wrapped for the direction of time): the
    # same first step (diffrax's PID controller picks its initial step only for a bare ODETerm, else 0.01)
    from diffrax._term import WrapTerm

    terms = WrapTerm(diffrax.ODETerm(f), jnp.where(t0 < t1, 1, -1))
    ctrl = _controller(rtol, atol, t1)
    tnext, cs = ctrl.init(terms, t0, t1, z0, dt0, args, solver.func, solver.error_order(terms))
    tnext = jnp.minimum(tnext, t1)
    ss = solver.init(terms, t0, tnext, z0, args)
    start = (t0, z0, ss, cs, jnp.asarray(False), tnext)
    tracked = separation is not None

    def plain_state(state):  # what the backward pass restarts from: the wrapped solver's own state
        t, z, ss, cs, mj, tn = state
        return t, z, (ss[0] if tracked else ss), cs, mj, tn

    checkpoints = jax.tree.map(lambda x: jnp.zeros((segments,) + jnp.shape(x), jnp.result_type(x)),
                               plain_state(start))
    counts0 = {k: jnp.zeros((), jnp.int64 if jax.config.jax_enable_x64 else jnp.int32)
               for k in ("num_steps", "num_accepted_steps", "num_rejected_steps")}
    zs = jnp.zeros((ts.shape[0],) + z0.shape, z0.dtype)

    def going(c):
        k, result = c[0], c[5]
        return (k < segments) & ((k == 0) | (result == MAX_STEPS_REACHED))

    def body(c):
        k, state, checkpoints, zs, counts, _, _ = c
        checkpoints = jax.tree.map(lambda b, x: b.at[k].set(x), checkpoints, plain_state(state))
        sol, end = _segment(f, solver, rtol, atol, steps, t1, args, state, dense=True)
        dense = sol.interpolation  # the last segment's is kept for the backward pass: it is not recomputed
        ta, tb = state[0], end[0]
        inside = ((ts > ta) | ((k == 0) & (ts == ta))) & (ts <= tb)
        values = jax.vmap(lambda tau: sol.evaluate(tau))(jnp.clip(ts, ta, tb))
        zs = jnp.where(inside[:, None], values, zs)
        counts = {key: v + sol.stats[key] for key, v in counts.items()}
        last = (dense.ts, dense.infos, sol.stats["num_accepted_steps"])
        return k + 1, end, checkpoints, zs, counts, sol.result._value, last

    init = (jnp.asarray(0), start, checkpoints, zs, counts0, jnp.asarray(0, jnp.int32), None)
    shapes = jax.eval_shape(lambda: body(init))  # the step counts' dtypes (diffrax's) and the dense output's shapes
    counts0 = {key: jnp.zeros(v.shape, v.dtype) for key, v in shapes[4].items()}
    last0 = jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes[6])
    init = init[:4] + (counts0, init[5], last0)
    k, end, checkpoints, zs, counts, code, last = jax.lax.while_loop(going, body, init)
    result = eqx.tree_at(lambda r: r._value, diffrax.RESULTS.successful, code)  # the last segment's
    if throw:
        zs = eqx.error_if(zs, code != 0, f"{OUT_OF_STEPS} {segments * steps} steps (or failed)")
    counts["max_steps"] = cap
    closest = end[2][1] if tracked else None
    out = (jax.vmap(unravel)(zs), _counts(counts), result, closest)
    return out, (checkpoints, k, last)


def saved_states(vector_field, solver, y0, args, t1, ts, *, rtol, atol, max_steps: int, adjoint: DiscreteAdjoint,
                 throw=True, progress_meter=None, dt0=None, separation=None) -> SavedSolution:
    """The states at output times ``ts`` of $\\dot y = f(t, y, \\mathrm{args})$, $y(0) = y_0$, up to ``t1``
    (diffrax, ``PIDController(rtol, atol)``, at most ``max_steps`` steps), differentiable in reverse mode by
    :class:`DiscreteAdjoint` with respect to ``y0``, the floating-point leaves of ``args``, ``t1`` and ``ts``.
    ``separation = (fn, n, linear)``: also track the closest approach (``solver_state[1]``, not differentiated)."""
    solver = DEFAULT_SOLVER() if solver is None else solver
    _tableau(solver)  # refuse other solvers before tracing the solve
    names = set(solver.interpolation_cls.__init__.__code__.co_varnames) & {"y0", "y1", "k"}
    if names != {"y0", "y1", "k"}:
        raise ValueError(f"DiscreteAdjoint needs a solver whose dense output is (y0, y1, k); "
                         f"{type(solver).__name__} is not supported with output times")
    if separation is not None:  # a jax.tree_util.Partial over traced parameters (the absolute model's): held
        # fixed, since the closest approach carries no gradient here and a custom_vjp takes no perturbed closure
        fixed = jax.tree.map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, separation[0])
        separation = (fixed,) + tuple(separation[1:])
    ys, stats, result, closest = _saved((y0, args, t1, ts), vector_field, solver, rtol, atol,
                                        (max_steps, adjoint.max_steps, adjoint.segment_steps), throw,
                                        progress_meter, dt0, separation)
    closest = jax.lax.stop_gradient(closest)  # documented: the closest approach carries no gradient here
    return SavedSolution(ts=ts, ys=ys, stats={**stats, "max_steps": max_steps}, result=result,
                         solver_state=(None, closest))
