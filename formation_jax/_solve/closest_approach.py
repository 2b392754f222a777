r"""Closest approach in continuous time: the minimum separation of every follower from the leader and between
followers over the whole solve, found in the solver's own dense output, not on the output grid.

:class:`ClosestApproachSolver` wraps the diffrax solver (``diffrax.AbstractWrappedSolver``: the step, its error
estimate and its dense output are the wrapped solver's, unchanged, so the solution is the same to the bit). After
every step from $t_0$ to $t_1$ it searches the step's local interpolant (the polynomial that diffrax's
``SaveAt(ts=...)`` and ``dense=True`` evaluate: for ``Tsit5`` its 4th-order continuous extension) for the minimum
of $d(t) = |\Delta p(t)|$ of every pair, $\Delta p$ the relative position of the pair and $\Delta v$ its rate:

1. from the step's start, the instant of closest approach of the straight-line motion,
   $t = t_0 - g/|\Delta v|^2$ with $g = \Delta p\cdot\Delta v = \tfrac12\,\mathrm d(d^2)/\mathrm dt$ (clamped to the
   step);
2. ``iterations - 1`` more Gauss-Newton steps on $g$ with $\Delta p$, $\Delta v$ of the interpolant there
   ($g' = |\Delta v|^2 + \Delta p\cdot\Delta a$ and $|\Delta p\cdot\Delta a| \ll |\Delta v|^2$ near a close approach,
   where it converges fast);
3. the smallest $d^2$ of the interpolant at those instants and of the step's end state (so the result is never
   above the step ends, never below the interpolant's true minimum).

The distance is stationary at its minimum, so an error $\delta t$ in the instant changes it by only
$|\Delta v|^2\delta t^2/(2d)$. A cubic Hermite search with Newton steps was tried first: the same answers, but twice
the cost per step of shared-stepping Monte Carlo (its many small operations per step do not fuse).

The running minimum and its instant live in the solver state, which diffrax keeps only for accepted steps; the
engines read it with ``SaveAt(solver_state=True)``. Memory is O(pairs), whatever the number of steps, so batched
campaigns get it for free. Positions in any frame whose components have the given rates (LVLH with $v = dp/dt$ seen
in LVLH, or ECI): $|\Delta p|$ is the same in every frame.

Cost per step and pair: ``iterations`` evaluations of the interpolant and a few flops (measured on shared-stepping
Monte Carlo, the cheapest per-step path: about +25 % per sample), in the steps where the search can end inside the
step: where for every pair the straight line from the step's start leaves it (separating at $t_0$: every iterate
stays at $t_0$, whose distance the running minimum already holds) or reaches the end still approaching, the step's
end is the step's minimum and the interpolant is not evaluated (a ``lax.cond``; under ``jax.vmap`` both branches
run). This leaves the result as it was, but for the last case, where the end's approach rate comes from the step's
end state rather than the interpolant there (the same to rounding): 17 % less time per group of shared-stepping
Monte Carlo in the seed scenario, where the followers separate from the leader. For linear
extractions (a selection of state components: the relative and relative-ECI engines) the interpolant is built for
the pair states alone; otherwise (the absolute engine, whose positions need the attitudes) the whole state is
interpolated.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["ClosestApproach", "ClosestApproachSolver", "pair_indices", "separation_matrices"]


class ClosestApproach(eqx.Module):
    """The running minimum over pairs: ``d2`` (P,) the smallest squared separation [m^2], ``t`` (P,) its instant."""

    d2: Float[Array, " P"]
    t: Float[Array, " P"]


def pair_indices(n: int, *, between_followers: bool = True, group: int | None = None) -> tuple[np.ndarray,
                                                                                                np.ndarray]:
    """Static pair lists ``(a, b)``: first the n follower-leader pairs ``(i, n)`` (row n stands for the leader,
    whose relative position is zero), then, with ``between_followers``, the follower pairs ``(i, j)``, ``i < j``,
    within each consecutive ``group`` of followers (default: all n together)."""
    a, b = list(range(n)), [n] * n
    if between_followers:
        g = n if group is None else group
        for s in range(0, n, g):
            for i in range(s, s + g):
                for j in range(i + 1, s + g):
                    a.append(i)
                    b.append(j)
    return np.asarray(a, dtype=np.int32), np.asarray(b, dtype=np.int32)


def separation_matrices(ca: ClosestApproach, n: int):
    """From the pair minima of :func:`pair_indices` (every follower pair): the distance to the leader (n,) and
    its instant (n,), and the (n, n) follower-follower distances and instants (``inf`` / ``nan`` on the
    diagonal)."""
    d = jnp.sqrt(ca.d2)
    a, b = pair_indices(n)
    d_ff = jnp.full(ca.d2.shape[:-1] + (n, n), jnp.inf, d.dtype)
    t_ff = jnp.full(ca.d2.shape[:-1] + (n, n), jnp.nan, d.dtype)
    if len(a) > n:
        ia, ib = a[n:], b[n:]
        d_ff = d_ff.at[..., ia, ib].set(d[..., n:]).at[..., ib, ia].set(d[..., n:])
        t_ff = t_ff.at[..., ia, ib].set(ca.t[..., n:]).at[..., ib, ia].set(ca.t[..., n:])
    return d[..., :n], ca.t[..., :n], d_ff, t_ff


def _stage_axis(leaf, y_leaf) -> int | None:
    """0 for a dense-info leaf shaped like the state, 1 for one with a leading stage axis (the ``k`` of RK)."""
    return jnp.ndim(leaf) - jnp.ndim(y_leaf)


class ClosestApproachSolver(diffrax.AbstractWrappedSolver):
    """``solver`` plus the running closest approach of every pair (module docstring).

    ``separation(y) -> (positions (n, 3), rates (n, 3))`` of the followers relative to the leader; ``linear``:
    whether it is a linear function of the state (then it is applied to the dense output's coefficients, and only
    the pair states are interpolated). ``pairs``: the static ``(a, b)`` lists of :func:`pair_indices`."""

    solver: diffrax.AbstractSolver
    separation: Callable = eqx.field(static=True)
    pairs: tuple[tuple[int, ...], tuple[int, ...]] = eqx.field(static=True)
    linear: bool = eqx.field(static=True, default=True)
    iterations: int = eqx.field(static=True, default=2)
    """Gauss-Newton steps per step and pair, each one evaluation of the interpolant (module docstring)."""

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def scan_kind(self):  # read by diffrax's adjoints; :func:`wrap` sets the wrapped solver's as they would
        return getattr(self.solver, "scan_kind", None)

    @property
    def interpolation_cls(self):  # the wrapped solver's own dense output
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)

    # ---- the pair states

    def _pair_state(self, y) -> Float[Array, "P 6"]:
        r"""$[\Delta p, \Delta v]$ of every pair from one state."""
        pos, vel = self.separation(y)
        x = jnp.concatenate([pos, vel], axis=-1)
        n = x.shape[0]
        a, b = (np.asarray(i) for i in self.pairs)
        if len(a) == n:  # the follower-leader pairs alone: the relative states themselves
            return x
        x = jnp.concatenate([x, jnp.zeros_like(x[:1])], axis=0)  # row n: the leader itself
        return x[a] - x[b]

    def init(self, terms, t0, t1, y0, args):
        x = self._pair_state(y0)
        d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
        return self.solver.init(terms, t0, t1, y0, args), ClosestApproach(d2=d2, t=jnp.full_like(d2, t0))

    def _dense_pairs(self, t0, t1, dense_info, y0):
        """``pair_at(t (P,)) -> (P, 6)``: every pair's state at its own instant, from the step's interpolant."""
        cls = self.solver.interpolation_cls
        if self.linear:  # interpolate the pair states alone: the extraction commutes with the interpolant
            def small(leaf_tree):
                stage = _stage_axis(jax.tree.leaves(leaf_tree)[0], jax.tree.leaves(y0)[0])
                return jax.vmap(self._pair_state)(leaf_tree) if stage == 1 else self._pair_state(leaf_tree)

            info = {k: small(v) for k, v in dense_info.items()}
            axes = {k: (1 if jnp.ndim(v) == 3 else 0) for k, v in info.items()}

            def one(t, inf):
                return cls(t0=t0, t1=t1, **inf).evaluate(t)

            return lambda t: jax.vmap(one, in_axes=(0, axes))(t, info)

        def pair_at(t):
            return jax.vmap(lambda tk, k: self._pair_state(cls(t0=t0, t1=t1, **dense_info).evaluate(tk))[k])(
                t, jnp.arange(t.shape[0]))

        return pair_at

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, ca = solver_state
        y1, y_error, dense_info, inner, result = self.solver.step(terms, t0, t1, y0, args, inner, made_jump)
        x0, x1 = self._pair_state(y0), self._pair_state(y1)
        end_d2, end_t = jnp.sum(x1[:, :3] ** 2, axis=-1), jnp.full_like(x1[:, 0], t1)  # the step's end

        def newton(x, t):  # Gauss-Newton on g = dp . dv (from the start: the straight-line closest point)
            vv = jnp.sum(x[:, 3:] ** 2, axis=-1)
            g = jnp.sum(x[:, :3] * x[:, 3:], axis=-1)
            return jnp.clip(t - g / jnp.where(vv > 0.0, vv, 1.0), t0, t1)

        def search(_):
            pair_at = self._dense_pairs(t0, t1, dense_info, y0)
            best_d2, best_t = end_d2, end_t
            t = t_a  # the first iterate, from the step's start (computed below for the branch's condition)
            for k in range(1, self.iterations + 1):
                x = pair_at(t)  # the interpolant at the current instant
                d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
                better = d2 < best_d2
                best_d2, best_t = jnp.where(better, d2, best_d2), jnp.where(better, t, best_t)
                if k < self.iterations:
                    t = newton(x, t)
            return best_d2, best_t

        # the search can find an instant inside the step only for a pair whose straight line from the start points
        # into the step (t_a > t_0; else every iterate stays at t_0, whose distance the running minimum holds) and
        # either ends inside it or reaches the step's end already receding; where no pair does (most steps:
        # separating, or approaching throughout), the step's end is its minimum and the interpolant is not evaluated
        # (a branch, not a select, outside jax.vmap)
        t_a = newton(x0, jnp.full_like(end_t, t0))
        g1 = jnp.sum(x1[:, :3] * x1[:, 3:], axis=-1)
        inside = (t_a > t0) & ((t_a < t1) | (g1 > 0.0))
        best_d2, best_t = jax.lax.cond(jnp.any(inside), search, lambda _: (end_d2, end_t), None)
        better = best_d2 < ca.d2
        ca = ClosestApproach(d2=jnp.where(better, best_d2, ca.d2), t=jnp.where(better, best_t, ca.t))
        return y1, y_error, dense_info, (inner, ca), result


def of_solution(sol) -> ClosestApproach:
    """The pair minima of a solve made with the wrapped solver and ``SaveAt(solver_state=True)`` (the second half
    of its final solver state)."""
    return sol.solver_state[1]


def trajectory_fields(sol, n: int) -> dict:
    """The closest-approach fields of :class:`formation_jax.Trajectory` from a solve made with
    ``integrate(..., separation=...)``."""
    if sol.solver_state is None:
        return {}
    d, t, d_ff, t_ff = separation_matrices(of_solution(sol), n)
    return dict(min_separation_m=d, min_separation_t_s=t, min_follower_separation_m=d_ff,
                min_follower_separation_t_s=t_ff)


def wrap(solver, separation, n: int, *, linear: bool = True, between_followers: bool = True,
         group: int | None = None, adjoint=None) -> ClosestApproachSolver:
    """``solver`` (default: the package's) wrapped to track the closest approach of the pairs of
    :func:`pair_indices`. ``adjoint``: the solve's (None: ``RecursiveCheckpointAdjoint``). diffrax's
    ``ForwardMode`` and ``DirectAdjoint`` give a Runge-Kutta solver without a ``scan_kind`` the stage loop they can
    differentiate ("lax", "bounded"), which they cannot do through the wrapper: done here, for exactly those two
    (``RecursiveCheckpointAdjoint`` keeps the solver's own; giving it "bounded" changes its gradients at the
    tolerance level, 2e-8 relative on the gradient tests)."""
    from .ode import DEFAULT_SOLVER

    solver = DEFAULT_SOLVER() if solver is None else solver
    if isinstance(solver, diffrax.AbstractRungeKutta) and solver.scan_kind is None:
        kind = {diffrax.ForwardMode: "lax", diffrax.DirectAdjoint: "bounded"}.get(type(adjoint))
        if kind is not None:
            solver = eqx.tree_at(lambda s: s.scan_kind, solver, kind, is_leaf=lambda x: x is None)
    if isinstance(separation, jax.tree_util.Partial):  # a static field: its arrays closed over, not static leaves
        fn = separation
        separation = lambda y: fn(y)  # noqa: E731
    a, b = pair_indices(n, between_followers=between_followers, group=group)
    return ClosestApproachSolver(solver=solver, separation=separation, pairs=(tuple(a.tolist()), tuple(b.tolist())),
                                 linear=linear)
