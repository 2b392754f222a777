r"""The state transition matrix of the nonlinear model: :func:`state_transition_matrix`.

$\Phi_f = \partial [p_f(T); v_f(T)] / \partial [p_f(0); v_f(0)]$ for every follower $f$, $T$ the scenario's duration,
in the package's LVLH convention ($p$ in LVLH, $v = dp/dt$ seen in LVLH, conventions.md). It is the derivative of the
solve itself, by forward-mode AD through diffrax (``diffrax.ForwardMode``): whatever the scenario's model, its
perturbations (J2, drag, gravity gradient), a perturbed leader and a controller (then the closed-loop STM). For a
Keplerian leader and small separations it tends to the Yamanaka-Ankersen STM (``fj.linear.yamanaka_ankersen``),
which the tests check; unlike it, it holds at any separation and eccentricity, and with the perturbations on.

With ``attitude=True`` it is the 12x12 STM of $[p; v; \delta\theta; \omega]$: $\delta\theta$ a three-parameter
attitude error of the relative attitude $q = q_{lb,fb}$ about its nominal value, $q = \bar q \otimes
[1, \delta\theta/2] / |[1, \delta\theta/2]|$ at t = 0 and $\delta\theta = 2\,\mathrm{vec}(\bar q^* \otimes q) /
\mathrm{scal}(\bar q^* \otimes q)$ at $T$ (both equal to the rotation vector to first order, so the STM is the one of
any three-parameter set that agrees with it there, e.g. the rotation vector or twice the Gibbs vector), and
$\omega = \omega^{fb}_{lb,fb}$ in follower body axes.
"""

from __future__ import annotations

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._math.quaternion import quat_conjugate, quat_multiply
from .._scenario import Scenario, _require_x64
from .simulate import simulate


def _perturbed_attitude(q, dtheta):
    r"""$\bar q \otimes [1, \delta\theta/2]$, normalised: the attitude $\delta\theta$ away from $\bar q$ (body axes)."""
    dq = jnp.concatenate([jnp.ones_like(dtheta[..., :1]), 0.5 * dtheta], axis=-1)
    dq = dq / jnp.linalg.norm(dq, axis=-1, keepdims=True)
    return quat_multiply(q, dq)


def _attitude_error(q_nominal, q):
    r"""$2\,\mathrm{vec}(\bar q^* \otimes q)/\mathrm{scal}(\bar q^* \otimes q)$: zero at the nominal, sign-free."""
    e = quat_multiply(quat_conjugate(q_nominal), q)
    return 2.0 * e[..., 1:] / e[..., :1]


@eqx.filter_jit
def _stm(sc: Scenario, solver, attitude: bool):
    n = sc.followers.count
    # outputs at 0 and T only: the STM is over the whole duration, whatever the output grid
    sim = dataclasses.replace(sc.simulation, output_step_s=sc.simulation.duration_s, num_outputs=2)
    sc = eqx.tree_at(lambda s: s.simulation, sc, sim)
    f = sc.followers
    parts = [f.position_m, f.velocity_m_s]
    if attitude:  # the attitude error starts at zero, the rate at the scenario's
        parts += [jnp.zeros_like(f.angular_velocity_rad_s), f.angular_velocity_rad_s]
    x0 = jnp.concatenate(parts, axis=-1)  # (n, 6) or (n, 12)

    def final(x):
        leaves = (x[:, :3], x[:, 3:6])
        where = lambda s: (s.followers.position_m, s.followers.velocity_m_s)  # noqa: E731
        if attitude:
            leaves += (_perturbed_attitude(f.attitude, x[:, 6:9]), x[:, 9:12])
            where = lambda s: (s.followers.position_m, s.followers.velocity_m_s, s.followers.attitude,  # noqa: E731
                               s.followers.angular_velocity_rad_s)
        tr = simulate(eqx.tree_at(where, sc, leaves), solver=solver, adjoint=diffrax.ForwardMode())
        out = [tr.p[-1], tr.v[-1]]
        if attitude:  # about the nominal final attitude: the primal of this very solve
            out += [_attitude_error(jax.lax.stop_gradient(tr.q[-1]), tr.q[-1]), tr.w[-1]]
        return jnp.concatenate(out, axis=-1)

    # the whole (n, 6, n, 6) Jacobian: the followers do not act on each other in the models, but a user's
    # controller might couple them, so nothing is assumed; each follower's own block is its STM
    J = jax.jacfwd(final)(x0)
    i = jnp.arange(n)
    return J[i, :, i, :]


def state_transition_matrix(scenario: Scenario, *, solver: diffrax.AbstractSolver | None = None,
                            attitude: bool = False) -> Float[Array, "n 6 6"] | Float[Array, "n 12 12"]:
    r"""The STM of every follower over the scenario's duration $T$ (module docstring):
    $\Phi_f = \partial [p_f(T); v_f(T)] / \partial [p_f(0); v_f(0)]$ (n, 6, 6), LVLH, SI units.

    Forward-mode AD through the nonlinear solve (``diffrax.ForwardMode``), 6 n tangents: every model, perturbation
    and controller of the scenario is in it; jit-compiled once per scenario structure.

    Args:
        scenario: the formation; its followers' initial ``position_m``, ``velocity_m_s`` are the expansion point.
        solver: a diffrax solver; default ``diffrax.Tsit5()``.
        attitude: also the rotation: the (n, 12, 12) STM of $[p; v; \delta\theta; \omega]$ (module docstring),
            12 n tangents.

    Returns:
        (n, 6, 6): rows $[p(T); v(T)]$, columns $[p(0); v(0)]$; with ``attitude``, (n, 12, 12).

    Example:
        >>> import jax; jax.config.update("jax_enable_x64", True)
        >>> import formation_jax as fj
        >>> fj.state_transition_matrix(fj.load_scenario()).shape
        (1, 6, 6)
    """
    _require_x64()
    return _stm(scenario, solver, bool(attitude))
