r"""Closest approach in continuous time: the minimum separation of every follower from the leader and between
followers over the whole solve, found in the solver's own dense output, not on the output grid.

:class:`ClosestApproachSolver` wraps the diffrax solver (``diffrax.AbstractWrappedSolver``: the step, its error
estimate and its dense output are the wrapped solver's, unchanged, so the solution is the same to the bit). After
every step from $t_0$ to $t_1$ it searches the step's local interpolant (the polynomial that diffrax's
``SaveAt(ts=...)`` and ``dense=True`` evaluate: for ``Tsit5`` its 4th-order continuous extension) for the minimum
of $d(t) = |\Delta p(t)|$ of a pair, $\Delta p$ the relative position of the pair and $\Delta v$ its rate, and keeps
the smallest $d^2$ found at the searched instants and at the step ends (so the result is never above the step ends,
never below the interpolant's true minimum).

The running minima and their instants live in the solver state, which diffrax keeps only for accepted steps; the
engines read them with ``SaveAt(solver_state=True)`` and :func:`of_solution`. Memory is O(pairs), whatever the
number of steps, so batched campaigns get it for free. Positions in any frame whose components have the given
rates (LVLH with $v = dp/dt$ seen in LVLH, or ECI): $|\Delta p|$ is the same in every frame.

**The follower-leader pairs** (n of them): from the step's start, the instant of closest approach of the
straight-line motion, $t = t_0 - g/|\Delta v|^2$ with $g = \Delta p\cdot\Delta v = \tfrac12\,\mathrm d(d^2)/\mathrm
dt$ (clamped to the step), then ``iterations - 1`` Gauss-Newton steps on $g$ with $\Delta p$, $\Delta v$ of the
interpolant there ($g' = |\Delta v|^2 + \Delta p\cdot\Delta a$, and $|\Delta p\cdot\Delta a| \ll |\Delta v|^2$ near a
close approach, where it converges fast: the distance is stationary at its minimum, so an error $\delta t$ in the
instant changes it by only $|\Delta v|^2\delta t^2/(2d)$). The search runs in the steps where it can end inside the
step: where for every pair the straight line from the step's start leaves it (separating at $t_0$: every iterate
stays at $t_0$, whose distance the running minimum already holds) or reaches the end still approaching, the step's
end is the step's minimum and the interpolant is not evaluated (a ``lax.cond``; under ``jax.vmap`` both branches
run). Cost per step and pair: ``iterations`` evaluations of the interpolant and a few flops (measured on
shared-stepping Monte Carlo, the cheapest per-step path: about +25 % per sample; the branch took 17 % off a group
of the seed scenario, where the followers separate from the leader). A cubic Hermite search with Newton steps was
tried first: the same answers, twice the cost per step of shared-stepping Monte Carlo.

**The follower-follower pairs** ($n(n-1)/2$ of them) are searched by :func:`_turn_search`: Newton's method on the
interpolated positions' own $g = \Delta p\cdot\Delta p'$, with $g' = |\Delta p'|^2 + \Delta p\cdot\Delta v'$ (the
rates by ``jax.jvp`` of the interpolant), from the secant of $g$ over the step where it changes sign there (the
root bracketed: a step leaving the bracket is a bisection). Between followers hundreds of metres apart
$\Delta p\cdot\Delta a$ is not small, and the Gauss-Newton steps above stopped seconds off the minimum (centimetres
above the smallest distance on a 0.5 s output grid); this converges in the ``iterations`` evaluations.

With ``screen=True`` (the default, for a linear ``separation`` and every follower pair) only the pairs whose step
can hold a minimum that matters are searched, and everything else a step does per pair is a few flops on the step's
end states. A pair's step is searched, with its two end values and the Newton iterates as candidates, when

- $g_0 < 0 \le g_1$: the distance turns inside the step (its minimum is there), or
- $g_0 < 0$ and $d_1 \ge d_0$, or $g_1 \ge 0$ and $d_1 < d_0$: the ends' signs do not tell how its end values
  compare (two turns inside it at least).

*Why it is exact.* Every other step end is dominated: at an end $t_k$ whose two steps were not searched, if
$g_k < 0$ then $d_{k+1} < d_k$ with $g_{k+1} < 0$ (a chain that runs forward to a searched step or to the last end),
and if $g_k \ge 0$ then $d_{k-1} \le d_k$ with $g_{k-1} \ge 0$ (a chain that runs back to a searched step or to
$t = 0$). So the minimum over the recorded values (from $t = 0$ and the searched steps) and the last step's end
(added where the state is read as the minima) is the minimum over every step end, and it holds the search's
minimum of every step where the distance turns: the result of searching every pair in every step where one needs
it (``screen=False``: the same arithmetic, equal to rounding), but for steps with two turns and approaching ends,
where that search also starts from the straight-line instant (neither can promise such a minimum; both stay within
the bounds above).

*How the searched pairs are gathered.* The followers are taken in blocks of :data:`TILE` (32), and the pairs of
every two blocks form one (32, 32) tile, so that the pass over every pair is a broadcast between two short vectors
(vectorised, no gather of pair states). The flags of every chunk of 16 consecutive entries become one bit mask (a
product with the powers of two: the library call reads the flags once, where a reduction fused with their
computation ran several times slower inside the solver's loop). A round takes every chunk's highest and lowest
flagged entry (by the float exponent of the mask and of its lowest bit), ranks them by a running count (doubling
shifts), and searches them ``M`` at a time (about $n^2/2048$ slots, each found by a binary search on the counts): the
first batch always, the others only where the picks reach them, under a ``lax.cond`` whose condition is taken over a
``jax.vmap`` batch (equinox's ``unvmap_any``, as diffrax's own loop does, so that a vmapped solve runs them only where
one of its members needs them). A chunk with more than two flagged entries gives two more per round, at most eight
rounds in all: every flagged pair is searched. Only a pair whose distance turns is ever gathered: about one in 400
per step in the measured swarms.

*Cost per step* (measured, ``benchmarks/swarm.py`` and ``benchmarks/README.md``): about forty flops per pair in the
pass over the pairs, a round's few dozen small operations on the $n^2/32$ chunk picks, the search of the flagged
pairs (two interpolant evaluations each), and the records' $16$ bytes per pair that diffrax's loop selects by step
acceptance. Up to a few hundred followers the pass and the records cost less than the followers' own dynamics; at
1024 followers the $n^2$ part is several times larger. For non-linear extractions (the absolute engine, whose
positions need the attitudes) the whole state is interpolated and every pair takes the search of ``screen=False``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .wrapped import DelegatingSolver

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


# ----------------------------------------------------------------------------------------------
# The follower pairs' layout (module docstring): static, one per follower count


SLOTS = 1024
"""One searched slot per this many follower pairs (module docstring)."""
TILE = 32
"""Followers per block of the follower pairs' tiles (module docstring)."""


class _Layout:
    """The follower pairs in tiles (module docstring): the followers in ``B`` blocks of ``s`` (n rounded up to
    ``B * s``, the followers past n dummies), one (s, s) tile per pair of blocks ``ba[k] <= bb[k]`` (``NB`` tiles),
    entry ``(k, i, j)`` the followers ``ba[k] s + i`` and ``bb[k] s + j``, ``valid`` where both are real and the pair
    is counted once; chunks of ``Q`` consecutive entries (``C`` of them, chunk c the flat entries ``c Q`` to
    ``c Q + Q - 1``); ``M`` buffer slots; ``flat`` the flat entry of every follower pair in :func:`pair_indices`
    order."""

    def __init__(self, n: int, tile: int = 32):
        self.n = n
        self.s = s = tile if n > tile // 2 else n + n % 2
        self.Q = Q = min(16, s)
        self.B = B = -(-n // s)
        ba, bb = np.triu_indices(B)
        self.ba, self.bb = ba.astype(np.int32), bb.astype(np.int32)
        self.NB = NB = len(ba)
        i, j = np.arange(s)[None, :, None], np.arange(s)[None, None, :]
        a, b = ba[:, None, None] * s + i, bb[:, None, None] * s + j
        self.valid = (a < n) & (b < n) & ((ba < bb)[:, None, None] | (i < j))
        self.C = NB * s * s // Q
        pairs = n * (n - 1) // 2
        self.M = int(max(8, -(-pairs // SLOTS // 8) * 8))
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        index = lo * n - lo * (lo + 1) // 2 + (hi - lo - 1)  # the pair (lo, hi) in pair_indices' follower order
        flat = np.full(pairs, -1, np.int64)
        flat[index[self.valid]] = np.arange(NB * s * s).reshape(NB, s, s)[self.valid]
        assert (flat >= 0).all()
        self.flat = flat.astype(np.int32)

    def followers(self, e):
        """The two followers of the flat entries ``e`` (integer array)."""
        s = self.s
        k, r = e // (s * s), e % (s * s)
        return (jnp.take(jnp.asarray(self.ba), k, mode="clip") * s + r // s,
                jnp.take(jnp.asarray(self.bb), k, mode="clip") * s + r % s)

    def tiles(self, c):
        """The values ``c`` (N,) of the followers as the tiles' rows (NB, s, 1) and columns (NB, 1, s)."""
        cb = c.reshape(self.B, self.s)
        return (jnp.take(cb, jnp.asarray(self.ba), axis=0, mode="clip")[:, :, None],
                jnp.take(cb, jnp.asarray(self.bb), axis=0, mode="clip")[:, None, :])


def _layout(n: int) -> _Layout:
    return _cached_layout(n, TILE)


@functools.lru_cache(maxsize=16)
def _cached_layout(n: int, tile: int) -> _Layout:
    return _Layout(n, tile)


class _FollowerPairs(eqx.Module):
    """The follower pairs' part of the solver state: ``rec`` (E, 2) for every flat entry of the tiles of
    :class:`_Layout` the smallest squared distance recorded (at $t = 0$ and in the searched steps) and its instant
    (one array: one update per searched pair); ``x`` (n, 6) the followers' states at the last accepted step's end
    ``t_last``."""

    rec: Float[Array, "E 2"]
    x: Float[Array, "n 6"]
    t_last: Float[Array, ""]

    def minimum(self, n: int) -> ClosestApproach:
        """Every follower pair's minimum (:func:`pair_indices` order): the recorded one or the last step end's."""
        lay = _layout(n)
        a, b = pair_indices(n)
        dp = self.x[..., a[n:], :3] - self.x[..., b[n:], :3]
        end = jnp.sum(dp**2, axis=-1)
        d2, t = self.rec[..., lay.flat, 0], self.rec[..., lay.flat, 1]
        later = end < d2
        return ClosestApproach(d2=jnp.where(later, end, d2),
                               t=jnp.where(later, jnp.broadcast_to(self.t_last[..., None], t.shape), t))


class _Tracked(eqx.Module):
    """The screened solver's state beside the wrapped solver's: ``leader`` the follower-leader pairs (as in
    :class:`ClosestApproach`), ``followers`` the follower pairs (:class:`_FollowerPairs`). It reads as a
    :class:`ClosestApproach`: ``d2`` and ``t`` (P,) are every pair's minimum and instant in :func:`pair_indices`
    order (the followers' recorded minima with the last step's end), so that the solver state's second half is the
    closest approach for every reader of it (:func:`of_solution`, ``formation_jax._solve.adjoint``)."""

    leader: ClosestApproach
    followers: _FollowerPairs
    n: int = eqx.field(static=True)

    @property
    def d2(self):
        return jnp.concatenate([self.leader.d2, self.followers.minimum(self.n).d2], axis=-1)

    @property
    def t(self):
        return jnp.concatenate([self.leader.t, self.followers.minimum(self.n).t], axis=-1)


def _newton(x, t, t0, t1):
    """Gauss-Newton on $g = \\Delta p\\cdot\\Delta v$ from the pair states ``x`` (..., 6) at ``t``, clamped to the
    step (from the start: the straight-line closest point)."""
    vv = jnp.sum(x[..., 3:] ** 2, axis=-1)
    g = jnp.sum(x[..., :3] * x[..., 3:], axis=-1)
    return jnp.clip(t - g / jnp.where(vv > 0.0, vv, 1.0), t0, t1)


def _bit_index(m):
    """The index of the highest set bit of the positive ``m`` (int32 below 2**24; 0 where 0), from the exponent of
    its float32 (exact there)."""
    e = jnp.right_shift(jax.lax.bitcast_convert_type(m.astype(jnp.float32), jnp.int32), 23) - 127
    return jnp.maximum(e, 0)


def _prefix_count(ok):
    """Inclusive running count of ``ok`` (L,): within blocks of 64 and then over the blocks' counts, each by
    doubling shifts (a few elementwise passes: XLA's own prefix sum, or a triangular product, cost several times more
    inside the solver's loop on the CPU)."""
    x = ok.astype(jnp.int32)
    L = x.shape[0]
    B = 64 if L % 64 == 0 else 1
    x = x.reshape(L // B, B)
    k = 1
    while k < B:
        x = x + jnp.pad(x[:, :-k], ((0, 0), (k, 0)))
        k *= 2
    total = x[:, -1]
    c, k = total, 1
    while k < c.shape[0]:
        c = c + jnp.pad(c[:-k], (k, 0))
        k *= 2
    return (x + (c - total)[:, None]).reshape(L)


class ClosestApproachSolver(DelegatingSolver):
    """``solver`` plus the running closest approach of every pair (module docstring).

    ``separation(y) -> (positions (n, 3), rates (n, 3))`` of the followers relative to the leader; ``linear``:
    whether it is a linear function of the state (then it is applied to the dense output's coefficients, and only
    the followers' states are interpolated). ``pairs``: the static ``(a, b)`` lists of :func:`pair_indices`.
    ``screen``: screen the follower pairs (module docstring; with a linear ``separation`` and every follower pair),
    else search every pair in every step where one needs it."""

    separation: Callable = eqx.field(static=True)
    pairs: tuple[tuple[int, ...], tuple[int, ...]] = eqx.field(static=True)
    linear: bool = eqx.field(static=True, default=True)
    iterations: int = eqx.field(static=True, default=2)
    """Gauss-Newton steps per step and pair, each one evaluation of the interpolant (module docstring)."""
    screen: bool = eqx.field(static=True, default=True)

    @property
    def _screened_n(self) -> int | None:
        """The follower count where the follower pairs are screened (every follower pair, a linear separation,
        ``screen``), else None."""
        a, b = self.pairs
        n = b[0] if b else 0  # pair_indices starts with the follower-leader pairs (i, n)
        if not (self.screen and self.linear and n >= 2 and len(a) == n + n * (n - 1) // 2 and b[n - 1] == n):
            return None
        return n

    # ---- the pair states

    def _states(self, y) -> Float[Array, "n 6"]:
        pos, vel = self.separation(y)
        return jnp.concatenate([pos, vel], axis=-1)

    def _pair_state(self, y) -> Float[Array, "P 6"]:
        r"""$[\Delta p, \Delta v]$ of every pair from one state."""
        x = self._states(y)
        n = x.shape[0]
        a, b = (np.asarray(i) for i in self.pairs)
        if len(a) == n:  # the follower-leader pairs alone: the relative states themselves
            return x
        x = jnp.concatenate([x, jnp.zeros_like(x[:1])], axis=0)  # row n: the leader itself
        return x[a] - x[b]

    def init(self, terms, t0, t1, y0, args):
        inner = self.solver.init(terms, t0, t1, y0, args)
        n = self._screened_n
        if n is None:
            x = self._pair_state(y0)
            d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
            return inner, ClosestApproach(d2=d2, t=jnp.full_like(d2, t0))
        x = self._states(y0)
        d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
        d2_ff = self._tiles(x, _layout(n))[0].reshape(-1)
        rec = jnp.stack([d2_ff, jnp.full_like(d2_ff, t0)], axis=-1)
        return inner, _Tracked(leader=ClosestApproach(d2=d2, t=jnp.full_like(d2, t0)),
                               followers=_FollowerPairs(rec=rec, x=x, t_last=jnp.asarray(t0, d2.dtype)), n=n)

    def _dense_pairs(self, t0, t1, dense_info, y0, select=slice(None)):
        """``(at, at_jvp)``: the states (P', 6) of the pairs ``select`` of :func:`pair_indices` at their own
        instants ``t`` (P',) from the step's interpolant, and with their rates of change in ``t``."""
        cls = self.solver.interpolation_cls
        if self.linear:  # interpolate the pair states alone: the extraction commutes with the interpolant
            def small(leaf_tree):
                stage = _stage_axis(jax.tree.leaves(leaf_tree)[0], jax.tree.leaves(y0)[0])
                x = jax.vmap(self._pair_state)(leaf_tree) if stage == 1 else self._pair_state(leaf_tree)
                return x[..., select, :]

            info = {k: small(v) for k, v in dense_info.items()}
            return _evaluator(cls, t0, t1, info), _evaluator(cls, t0, t1, info, rate=True)

        index = jnp.arange(len(self.pairs[0]))[select]

        def one(tk, k):
            return self._pair_state(cls(t0=t0, t1=t1, **dense_info).evaluate(tk))[k]

        def one_jvp(tk, k):
            return jax.jvp(lambda u: one(u, k), (tk,), (jnp.ones_like(tk),))

        return (lambda t: jax.vmap(one)(t, index)), (lambda t: jax.vmap(one_jvp)(t, index))

    def _follower_info(self, dense_info, y0):
        """The dense output's coefficients of the followers' states (n, 6) alone (a linear separation)."""
        def small(leaf_tree):
            stage = _stage_axis(jax.tree.leaves(leaf_tree)[0], jax.tree.leaves(y0)[0])
            return jax.vmap(self._states)(leaf_tree) if stage == 1 else self._states(leaf_tree)

        return {k: small(v) for k, v in dense_info.items()}

    # ---- the search

    def _search(self, x0, x1, pair_at, t0, t1, ca: ClosestApproach) -> ClosestApproach:
        """Every pair of ``x0``, ``x1`` (P, 6) searched in the steps where one can have its minimum inside."""
        end_d2, end_t = jnp.sum(x1[:, :3] ** 2, axis=-1), jnp.full_like(x1[:, 0], t1)  # the step's end

        def search(_):
            best_d2, best_t = end_d2, end_t
            t = t_a  # the first iterate, from the step's start (computed below for the branch's condition)
            for k in range(1, self.iterations + 1):
                x = pair_at(t)  # the interpolant at the current instant
                d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
                better = d2 < best_d2
                best_d2, best_t = jnp.where(better, d2, best_d2), jnp.where(better, t, best_t)
                if k < self.iterations:
                    t = _newton(x, t, t0, t1)
            return best_d2, best_t

        # the search can find an instant inside the step only for a pair whose straight line from the start points
        # into the step (t_a > t_0; else every iterate stays at t_0, whose distance the running minimum holds) and
        # either ends inside it or reaches the step's end already receding; where no pair does (most steps:
        # separating, or approaching throughout), the step's end is its minimum and the interpolant is not evaluated
        # (a branch, not a select, outside jax.vmap)
        t_a = _newton(x0, jnp.full_like(end_t, t0), t0, t1)
        g1 = jnp.sum(x1[:, :3] * x1[:, 3:], axis=-1)
        inside = (t_a > t0) & ((t_a < t1) | (g1 > 0.0))
        best_d2, best_t = jax.lax.cond(jnp.any(inside), search, lambda _: (end_d2, end_t), None)
        better = best_d2 < ca.d2
        return ClosestApproach(d2=jnp.where(better, best_d2, ca.d2), t=jnp.where(better, best_t, ca.t))

    @property
    def _leader_pairs(self) -> int:
        """How many of the pairs are follower-leader pairs (those of :func:`pair_indices` with the leader, first)."""
        b = self.pairs[1]
        return sum(1 for k in b if k == b[0]) if b else 0

    def _search_turns(self, x0, x1, evaluators, t0, t1, ca: ClosestApproach) -> ClosestApproach:
        """The follower pairs ``x0``, ``x1`` (P', 6) of the all-pairs search: every pair searched by
        :func:`_turn_search` in the steps where one can have its minimum inside (as :meth:`_search`), the running
        minimum kept at every step end."""
        at, at_jvp = evaluators
        end_d2, end_t = jnp.sum(x1[:, :3] ** 2, axis=-1), jnp.full_like(x1[:, 0], t1)
        t_a = _newton(x0, jnp.full_like(end_t, t0), t0, t1)
        g1 = jnp.sum(x1[:, :3] * x1[:, 3:], axis=-1)
        inside = (t_a > t0) & ((t_a < t1) | (g1 > 0.0))
        best_d2, best_t = jax.lax.cond(
            jnp.any(inside), lambda _: _turn_search(x0, x1, at, at_jvp, t0, t1, self.iterations),
            lambda _: (end_d2, end_t), None)
        better = best_d2 < ca.d2
        return ClosestApproach(d2=jnp.where(better, best_d2, ca.d2), t=jnp.where(better, best_t, ca.t))

    # ---- the screened follower pairs (module docstring)

    def _tiles(self, x, lay: _Layout):
        """Every follower pair's $d^2$ and $g$ from the followers' states ``x`` (n, 6), in the tiles (NB, s, s)."""
        N = lay.B * lay.s
        if N > lay.n:
            x = jnp.concatenate([x, jnp.zeros((N - lay.n, 6), x.dtype)], axis=0)  # the dummies
        t = [lay.tiles(x[:, k]) for k in range(6)]
        dp = [t[k][0] - t[k][1] for k in range(3)]
        dv = [t[k + 3][0] - t[k + 3][1] for k in range(3)]
        return dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2], dp[0] * dv[0] + dp[1] * dv[1] + dp[2] * dv[2]

    def _masks(self, x0, x1, lay: _Layout):
        """The searched pairs of the step (module docstring) as one bit mask per chunk (C,): a pass over every pair
        from the step's end states, then a product with the powers of two (a library call that reads the flags
        once: a reduction fused with them ran several times slower)."""
        d0, g0 = self._tiles(x0, lay)
        d1, g1 = self._tiles(x1, lay)
        neg0, pos1 = g0 < 0.0, g1 >= 0.0
        flags = jnp.asarray(lay.valid) & ((neg0 & (pos1 | (d1 >= d0))) | (pos1 & (d1 < d0)))
        powers = jnp.asarray(2.0 ** np.arange(lay.Q), jnp.float32)
        return jnp.dot(flags.astype(jnp.float32).reshape(lay.C, lay.Q), powers).astype(jnp.int32)

    def _round(self, carry, search, lay: _Layout, *, first: bool):
        """One round: the highest and the lowest flagged entry of every chunk (its picks), searched in batches of
        ``M`` slots by their rank, and cleared from the masks. The first round's first batch always runs; the other
        batches where the picks reach them (their conditions taken over a jax.vmap batch, with equinox's
        ``unvmap_any`` as diffrax's own loop does, so that a vmapped solve runs them only where one of its members
        needs them)."""
        rec, masks = carry
        M, Q, C = lay.M, lay.Q, lay.C
        low = masks & -masks
        top, bottom = _bit_index(masks), _bit_index(low)  # the highest set bit of each, by the float exponent
        chunk = jnp.arange(C, dtype=jnp.int32) * Q
        cand = jnp.concatenate([chunk + top, chunk + bottom])
        ok = jnp.concatenate([masks != 0, masks != low])
        count = _prefix_count(ok)  # inclusive: the rank of a pick is its count - 1
        total = count[-1]

        def batch(b, rec):
            rank = b * M + jnp.arange(M, dtype=count.dtype)
            at = jnp.searchsorted(count, rank + 1, side="left", method="scan_unrolled")
            return search(jnp.take(cand, at, mode="clip"), rank < total, rec)

        batches = -(-cand.shape[0] // M)

        def others(rec, start):
            return jax.lax.fori_loop(start, batches, lambda b, r: jax.lax.cond(
                eqxi.unvmap_any(total > b * M), functools.partial(batch, b), lambda q: q, r), rec)

        if first:
            rec = batch(0, rec)
            if batches > 1:
                rec = jax.lax.cond(eqxi.unvmap_any(total > M), functools.partial(others, start=1), lambda r: r, rec)
        else:
            rec = others(rec, 0)
        rest = jnp.where(masks != 0, masks & ~low & ~jnp.left_shift(np.int32(1), top), 0)
        return rec, rest

    def _search_slots(self, slots, filled, rec: _FollowerPairs, x0, x1, info, t0, t1, lay: _Layout):
        """The search of the pairs in ``slots`` (flat entries; their step ends and Gauss-Newton iterates), folded
        into the recorded minima."""
        a, b = lay.followers(slots)
        a, b = jnp.minimum(a, lay.n - 1), jnp.minimum(b, lay.n - 1)  # a slot left empty: any follower
        x0p = jnp.take(x0, a, axis=0, mode="clip") - jnp.take(x0, b, axis=0, mode="clip")
        x1p = jnp.take(x1, a, axis=0, mode="clip") - jnp.take(x1, b, axis=0, mode="clip")
        d0 = jnp.sum(x0p[:, :3] ** 2, axis=-1)
        pinfo = {k: jnp.take(v, a, axis=-2, mode="clip") - jnp.take(v, b, axis=-2, mode="clip")
                 for k, v in info.items()}
        cls = self.solver.interpolation_cls
        best_d2, best_t = _turn_search(x0p, x1p, _evaluator(cls, t0, t1, pinfo),
                                       _evaluator(cls, t0, t1, pinfo, rate=True), t0, t1, self.iterations)
        later = d0 <= best_d2  # the step's start (a candidate where the records are kept lazily)
        best_d2, best_t = jnp.where(later, d0, best_d2), jnp.where(later, t0, best_t)
        size = rec.rec.shape[0]
        old = jnp.take(rec.rec[:, 0], slots, mode="clip")
        # the filled slots are distinct entries; the others go past the end, each to its own place (dropped)
        at = jnp.where(filled & (best_d2 < old), slots, size + jnp.arange(slots.shape[0], dtype=slots.dtype))
        new = rec.rec.at[at].set(jnp.stack([best_d2, best_t], axis=-1), mode="drop", unique_indices=True)
        return eqx.tree_at(lambda r: r.rec, rec, new)

    def _follower_step(self, fp: _FollowerPairs, x0, x1, info, t0, t1, lay: _Layout) -> _FollowerPairs:
        masks = self._masks(x0, x1, lay)
        search = functools.partial(self._search_slots, x0=x0, x1=x1, info=info, t0=t0, t1=t1, lay=lay)
        rec, rest = self._round((fp, masks), search, lay, first=True)
        # chunks with more than two flagged entries: two more of each per round, at most Q / 2 rounds in all
        rounds = lay.Q // 2 - 1
        if rounds > 0:
            def again(i, carry):
                return jax.lax.cond(eqxi.unvmap_any(carry[1] != 0),
                                    functools.partial(self._round, search=search, lay=lay, first=False),
                                    lambda c: c, carry)

            rec, rest = jax.lax.cond(eqxi.unvmap_any(rest != 0), lambda c: jax.lax.fori_loop(0, rounds, again, c),
                                     lambda c: c, (rec, rest))
        return _FollowerPairs(rec=rec.rec, x=x1, t_last=jnp.asarray(t1, fp.t_last.dtype))

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, state = solver_state
        y1, y_error, dense_info, inner, result = self.solver.step(terms, t0, t1, y0, args, inner, made_jump)
        n = self._screened_n
        if n is None:  # every pair searched in every step where one needs it
            x0, x1 = self._pair_state(y0), self._pair_state(y1)
            m = self._leader_pairs
            lead = ClosestApproach(d2=state.d2[:m], t=state.t[:m])
            lead = self._search(x0[:m], x1[:m], self._dense_pairs(t0, t1, dense_info, y0, slice(0, m))[0], t0, t1,
                                lead)
            if x0.shape[0] > m:
                ff = ClosestApproach(d2=state.d2[m:], t=state.t[m:])
                ff = self._search_turns(x0[m:], x1[m:], self._dense_pairs(t0, t1, dense_info, y0, slice(m, None)),
                                        t0, t1, ff)
                lead = ClosestApproach(d2=jnp.concatenate([lead.d2, ff.d2]), t=jnp.concatenate([lead.t, ff.t]))
            return y1, y_error, dense_info, (inner, lead), result
        x0, x1 = self._states(y0), self._states(y1)
        info = self._follower_info(dense_info, y0)
        leader = self._search(x0, x1, _evaluator(self.solver.interpolation_cls, t0, t1, info), t0, t1, state.leader)
        followers = self._follower_step(state.followers, x0, x1, info, t0, t1, _layout(n))
        return y1, y_error, dense_info, (inner, _Tracked(leader=leader, followers=followers, n=n)), result


def _evaluator(cls, t0, t1, info, rate: bool = False):
    """``at(t (P,)) -> (P, 6)``: the interpolant of the pair states ``info`` (leaves (P, 6) or (stages, P, 6)), each
    pair at its own instant; with ``rate``, ``(value, its derivative in t)``."""
    axes = {k: (1 if jnp.ndim(v) == 3 else 0) for k, v in info.items()}

    def one(t, inf):
        return cls(t0=t0, t1=t1, **inf).evaluate(t)

    def one_jvp(t, inf):
        return jax.jvp(lambda u: one(u, inf), (t,), (jnp.ones_like(t),))

    return lambda t: jax.vmap(one_jvp if rate else one, in_axes=(0, axes))(t, info)


def _turn_search(x0, x1, at, at_jvp, t0, t1, iterations: int):
    r"""The smallest $d^2$ (P,) and its instant of the pairs ``x0``, ``x1`` (P, 6) in the step's interpolant ``at``
    (and ``at_jvp``, with the rates in $t$): the step's end and ``iterations`` iterates of Newton's method on
    $g = \Delta p\cdot\Delta p'$ (the derivative of $\tfrac12 d^2$ of the interpolated positions), with
    $g' = |\Delta p'|^2 + \Delta p\cdot\Delta v'$, from the secant of $g$ over the step where it changes sign there
    (the distance turns inside: the root stays bracketed, a step leaving the bracket is a bisection) and else from the
    straight-line closest point of the step's start. Gauss-Newton ($g' \approx |\Delta v|^2$) converged slowly for
    pairs hundreds of metres apart, whose $\Delta p\cdot\Delta a$ is not small (a few seconds off after two steps,
    centimetres above the minimum over a 0.5 s output grid)."""
    g0 = jnp.sum(x0[:, :3] * x0[:, 3:], axis=-1)
    g1 = jnp.sum(x1[:, :3] * x1[:, 3:], axis=-1)
    best_d2, best_t = jnp.sum(x1[:, :3] ** 2, axis=-1), jnp.full_like(g0, t1)
    turns = (g0 < 0.0) & (g1 >= 0.0)
    secant = t0 + (t1 - t0) * (-g0) / jnp.where(turns, g1 - g0, 1.0)
    t = jnp.where(turns, jnp.clip(secant, t0, t1), _newton(x0, jnp.full_like(g0, t0), t0, t1))
    lo, hi = jnp.full_like(g0, t0), jnp.full_like(g0, t1)
    for k in range(1, iterations + 1):
        if k < iterations:
            x, dx = at_jvp(t)
        else:
            x = at(t)
        d2 = jnp.sum(x[:, :3] ** 2, axis=-1)
        better = d2 < best_d2
        best_d2, best_t = jnp.where(better, d2, best_d2), jnp.where(better, t, best_t)
        if k < iterations:
            g = jnp.sum(x[:, :3] * dx[:, :3], axis=-1)
            gp = jnp.sum(dx[:, :3] ** 2, axis=-1) + jnp.sum(x[:, :3] * dx[:, 3:], axis=-1)
            gn = jnp.sum(dx[:, :3] ** 2, axis=-1)
            step = g / jnp.where(gp > 0.0, gp, jnp.where(gn > 0.0, gn, 1.0))
            lo, hi = jnp.where(turns & (g < 0.0), t, lo), jnp.where(turns & (g >= 0.0), t, hi)
            t_new = t - step
            t = jnp.where(turns & ((t_new <= lo) | (t_new >= hi)), 0.5 * (lo + hi), jnp.clip(t_new, t0, t1))
    return best_d2, best_t


def of_solution(sol) -> ClosestApproach:
    """The pair minima of a solve made with the wrapped solver and ``SaveAt(solver_state=True)`` (the second half
    of its final solver state; with screened follower pairs, a state that reads as a :class:`ClosestApproach`)."""
    return sol.solver_state[1]


def trajectory_fields(sol, n: int) -> dict:
    """The closest-approach fields of :class:`formation_jax.Trajectory` from a solve made with
    ``integrate(..., separation=...)``."""
    if sol.solver_state is None:
        return {}
    d, t, d_ff, t_ff = separation_matrices(of_solution(sol), n)
    return dict(min_separation_m=d, min_separation_t_s=t, min_follower_separation_m=d_ff,
                min_follower_separation_t_s=t_ff)


def stage_loop_for(solver, adjoint):
    """``solver`` with the stage loop ``adjoint`` can differentiate through a wrapper (:func:`wrap`'s docstring):
    diffrax's ``ForwardMode`` and ``DirectAdjoint`` set it on a bare Runge-Kutta solver, not on one inside another
    solver."""
    if isinstance(solver, diffrax.AbstractRungeKutta) and solver.scan_kind is None:
        kind = {diffrax.ForwardMode: "lax", diffrax.DirectAdjoint: "bounded"}.get(type(adjoint))
        if kind is not None:
            solver = eqx.tree_at(lambda s: s.scan_kind, solver, kind, is_leaf=lambda x: x is None)
    return solver


def wrap(solver, separation, n: int, *, linear: bool = True, between_followers: bool = True,
         group: int | None = None, adjoint=None, screen: bool = True) -> ClosestApproachSolver:
    """``solver`` (default: the package's) wrapped to track the closest approach of the pairs of
    :func:`pair_indices`. ``adjoint``: the solve's (None: ``RecursiveCheckpointAdjoint``). diffrax's
    ``ForwardMode`` and ``DirectAdjoint`` give a Runge-Kutta solver without a ``scan_kind`` the stage loop they can
    differentiate ("lax", "bounded"), which they cannot do through the wrapper: done here, for exactly those two
    (``RecursiveCheckpointAdjoint`` keeps the solver's own; giving it "bounded" changes its gradients at the
    tolerance level, 2e-8 relative on the gradient tests). ``screen``: screen the follower pairs (module docstring;
    False: the all-pairs search, the same minima to rounding)."""
    from .ode import DEFAULT_SOLVER

    solver = stage_loop_for(DEFAULT_SOLVER() if solver is None else solver, adjoint)
    if isinstance(separation, jax.tree_util.Partial):  # a static field: its arrays closed over, not static leaves
        fn = separation
        separation = lambda y: fn(y)  # noqa: E731
    a, b = pair_indices(n, between_followers=between_followers, group=group)
    return ClosestApproachSolver(solver=solver, separation=separation, pairs=(tuple(a.tolist()), tuple(b.tolist())),
                                 linear=linear, screen=screen)
