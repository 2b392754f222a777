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
differentiated (``jax.grad`` with respect to the gains does not pay for the model parameters). Memory: the dense
output, room for ``max_steps`` steps of it (allocated whole; the limit counts rejected steps too). Reverse mode only:
``jax.jvp`` / ``jax.jacfwd`` need ``diffrax.ForwardMode()``.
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
from .ode import DEFAULT_SOLVER, solve_ode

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
        max_steps: how many steps the forward pass can store (and the solve's step limit, accepted and rejected
            steps together, while differentiated; default 4096). The storage is allocated, and written, whole at
            every gradient, so it costs time in proportion: on the seed tuning scenario (349 steps at its 3000 s
            horizon) 4096 made a gradient about a fifth slower than 1024, which is why
            :func:`formation_jax.tracking_cost` and :func:`formation_jax.tune` store 1024 by default
            (``benchmarks/README.md``). A differentiated solve that needs more steps raises an error saying so:
            raise it (:func:`formation_jax.tune` does so itself, once, four times over, at most to the scenario's
            ``max_steps``), or pass ``diffrax.RecursiveCheckpointAdjoint()``, whose memory does not grow with the
            steps.

    Only explicit Runge-Kutta solvers (diffrax's ``AbstractERK``: ``Tsit5``, ``Dopri5``, ``Dopri8``, ...) and
    reverse mode.
    """

    max_steps: int = eqx.field(static=True, default=4096)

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
        if not isinstance(self.max_steps, int) or isinstance(self.max_steps, bool) or self.max_steps <= 0:
            raise ValueError(f"DiscreteAdjoint(max_steps=...) must be a positive integer, got {self.max_steps!r}")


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

    cap = min(max_steps)  # never more steps than the solve itself may take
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
    saveat = diffrax.SaveAt(ts=ts, dense=True, solver_state=separation is not None)
    sol, unravel, n = _dense_solve(vector_field, y0, args, t1, saveat, _tracking(solver, separation, unravel0),
                                   rtol, atol, max_steps, throw, progress_meter, dt0)
    dense = sol.interpolation
    out = (jax.vmap(unravel)(sol.ys), _counts(sol.stats), sol.result, _closest(sol, separation))
    return out, (dense.ts, dense.infos, n)


@_saved.def_bwd
def _saved_bwd(residuals, cot, perturbed, vjp_arg, vector_field, solver, rtol, atol, max_steps, throw,
               progress_meter, dt0, separation):
    step_ts, infos, n = residuals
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

    def interpolate(tk, tk1, info, tau):  # the step's own local interpolation, as diffrax saved the output
        return solver.interpolation_cls(t0=tk, t1=tk1, **info).evaluate(tau)

    def step(carry):
        k, j, zb, thb, t1b, tsb = carry
        k = k - 1
        tk, tk1 = step_ts[k], step_ts[k + 1]
        info = jax.tree.map(lambda x: x[k], infos)

        # the outputs this step saved: tau_j in (t_k, t_{k+1}] (and tau = t_0 in the first step), latest first
        def take(c):
            return (c[0] >= 0) & ((k == 0) | (ts[jnp.maximum(c[0], 0)] > tk))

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
            t1b = t1b + jnp.where(k == n - 1, hb + tk1b, 0.0)
        return k, j, zb, thb, t1b, tsb

    init = (n, jnp.asarray(T - 1), jnp.zeros_like(z0), theta0, jnp.zeros_like(t1), jnp.zeros_like(ts))
    _, _, zb, thb, t1b, tsb = jax.lax.while_loop(lambda c: c[0] > 0, step, init)
    y0bar = jax.tree.map(lambda g, p: g if p else None, unravel(zb), p_y0)
    return y0bar, thb, (t1b if p_t1 else None), (tsb if p_ts else None)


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
                                        (max_steps, adjoint.max_steps), throw, progress_meter, dt0, separation)
    closest = jax.lax.stop_gradient(closest)  # documented: the closest approach carries no gradient here
    return SavedSolution(ts=ts, ys=ys, stats={**stats, "max_steps": max_steps}, result=result,
                         solver_state=(None, closest))
