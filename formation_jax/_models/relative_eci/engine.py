r"""Seed 002's 6DOF model referenced in the inertial frame (Sec. 3.4), integrated: ``model = "relative-eci"``.

The generalised coordinates are $\gamma = [p^i; q_a]$ (7 per follower): $p^i = R_l^i p$, the relative position
$r_f - r_l$ in ECI components, and $q_a = q_{lb,fb}$. The state holds $\gamma$ and $\dot\gamma$; the velocities
of seed 002 eq. (31), $x_2 = [v; \omega]$, are recovered with the pseudo-inverse $J^\dagger$ of eq. (34)
(:mod:`formation_jax._models.relative_eci.matrices`, with its corrected $4 T(q)^T$ block).

**What $\dot\gamma$ is.** The seed writes $\dot\gamma = J x_2$ with $J = \mathrm{diag}(R_l^i, T(q_a))$. The
quaternion rows hold ($\dot q_a = T(q_a)\omega$). The position rows do not: $v$ is $\dot p$ as seen in LVLH,
and LVLH rotates at $\omega_{i,l} = \dot\nu e_h$, so

$$\dot p^i = R_l^i (v + \dot\nu e_h \times p), \qquad \dot\gamma = J x_2 + b,\quad
b = [R_l^i (\dot\nu e_h \times p); 0].$$

($\dot\gamma = J x_2$ would hold with the inertial relative velocity $v + \dot\nu e_h\times p$ in $x_2$, but
eq. (31) is written for $v$.) Hence $x_2 = J^\dagger(\dot\gamma - b)$, and substituting
$\dot x_2 = \dot J^\dagger(\dot\gamma - b) + J^\dagger(\ddot\gamma - \dot b)$ into eq. (31) and multiplying by
$J^{\dagger T}$ gives the seed's equation plus one term:

$$M_\gamma\ddot\gamma + C_\gamma\dot\gamma + D_\gamma\gamma + n_\gamma + n_b = J^{\dagger T}(U + W), \qquad
n_b = -J^{\dagger T}\left(M_f \tfrac{d}{dt}(J^\dagger b) + C J^\dagger b\right),$$

with $J^\dagger b = [\dot\nu e_h\times p; 0]$ and $\tfrac{d}{dt}(J^\dagger b) = [\ddot\nu e_h\times p +
\dot\nu e_h\times v; 0]$ (LVLH components). $D_\gamma\gamma = J^{\dagger T} D [p; 0]$ exactly, since
$J^\dagger\gamma = [p; 4T(q)^T q] = [p; 0]$.

**Solving for $\ddot\gamma$.** $M_\gamma = J^{\dagger T} M_f J^\dagger$ is singular, with null direction
$\tilde q = [0; q_a]$ (the seed's semi-definiteness). Its equation fixes $J^\dagger\ddot\gamma$ (6 numbers); the
seventh, $q_a\cdot\ddot q_a$, comes from the unit-norm constraint $c = (|q_a|^2 - 1)/2 = 0$, here with
critically damped Baumgarte stabilisation $\ddot c + 2k\dot c + k^2 c = 0$ (k of the relative model's
quaternion stabilisation): $\sigma = q_a\cdot\ddot q_a = -|\dot q_a|^2 - 2k\,q_a\cdot\dot q_a - k^2 c$. Since
$\tilde q^T M_\gamma = 0$ and $\tilde q^T J^{\dagger T} = 0$, the single positive-definite system
$(M_\gamma + \tilde q\tilde q^T)\ddot\gamma = \mathrm{rhs} + \tilde q\,\sigma$ gives both exactly. It is solved in
closed form (:func:`solve_constrained`): $M_\gamma = \mathrm{diag}(m_f 1, 16\,T J_f T^T)$, and with
$E = [2T(q_a), q_a]$, $E^T E = |q_a|^2 1$, the rotation block is $E\,\mathrm{diag}(4 J_f, 1) E^T$.

The leader (true anomaly, or its ECI state when perturbed, $q_{l,lb}$, $\omega^{lb}_{i,lb}$) is integrated as in
the relative model, and the output is converted to the relative coordinates of :class:`Trajectory`. With a
perturbed leader (``perturbations.leader``) LVLH turns at the osculating frame's $\omega_l$: $b$ holds
$\omega_l\times p$, $\tfrac{d}{dt}(J^\dagger b) = [\dot\omega_l\times p + \omega_l\times v; 0]$, and C, D are
eq. (31)'s with $C_t = 2 m_f S(\omega_l)$, $D_t = m_f(\mu/r_f^3 + S(\dot\omega_l) + S(\omega_l)^2)$
(:func:`formation_jax._models.relative.matrices.C_6dof_rotating`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._io.trajectory import Trajectory
from ..._math.quaternion import quat_canonical, quat_rotate_inverse, quat_T
from ..._orbit.kepler import R_i_l
from ..._perturbations.gravity_gradient import gravity_gradient_torque
from ..._solve.closest_approach import trajectory_fields
from ..._solve.integrate import integrate, split_flight
from ..._solve.ode import output_times, result_code
from ..relative.dynamics import (
    QUATERNION_STABILIZATION,
    FormationState,
    LeaderKinematics,
    ModelParams,
    follower_perturbation_acceleration,
    initial_state,
    leader_kinematics,
    leader_track,
)
from ..relative.matrices import C_6dof, C_6dof_rotating, D_6dof, D_6dof_rotating, M_f, n_6dof
from ..relative.translation import follower_position, follower_radius
from .matrices import C_gamma, D_gamma, J_dagger, J_dagger_dot, n_gamma

if TYPE_CHECKING:  # the physics reads a scenario's fields; it does not import the file format
    from ..._scenario import Scenario


class ECIState(eqx.Module):
    """ODE state: the leader as in :class:`FormationState` (``nu``, ``q_l``, ``w_l``), and per follower
    $\\gamma = [p^i; q_a]$ as ``p_i`` (n, 3), ``q`` (n, 4) and $\\dot\\gamma$ as ``p_i_dot``, ``q_dot``."""

    nu: Float[Array, ""] | None
    q_l: Float[Array, 4]
    w_l: Float[Array, 3]
    p_i: Float[Array, "n 3"]
    q: Float[Array, "n 4"]
    p_i_dot: Float[Array, "n 3"]
    q_dot: Float[Array, "n 4"]
    r_l: Float[Array, 3] | None = None
    v_l: Float[Array, 3] | None = None


class ECIParams(eqx.Module):
    """The relative model's :class:`ModelParams` and the right ascension of the node (which $R_l^i$ needs)."""

    model: ModelParams
    raan: Float[Array, ""]


def _R_l_i(y, prm: ModelParams, raan, lk: LeaderKinematics):
    if lk.perturbed:
        return lk.R_i_l.T
    return R_i_l(raan, prm.inc, prm.argp, y.nu).T


def _x2(R_l_i, lk: LeaderKinematics, p_i, q, p_i_dot, q_dot):
    """$x_2 = J^\\dagger(\\dot\\gamma - b)$ and $p = R_i^l p^i$, $b = [R_l^i(\\omega_l\\times p); 0]$."""
    p = R_l_i.T @ p_i
    wp = lk.transport(p)
    b = jnp.concatenate([R_l_i @ wp, jnp.zeros_like(q)])
    x2 = J_dagger(R_l_i, q) @ (jnp.concatenate([p_i_dot, q_dot]) - b)
    return p, x2


def solve_constrained(m, J_inv, q, x):
    r"""$\ddot\gamma = (M_\gamma + \tilde q\tilde q^T)^{-1} x$, $\tilde q = [0; q]$, in closed form.

    $M_\gamma = J^{\dagger T} M_f J^\dagger = \mathrm{diag}(m 1, 16\,T(q) J T(q)^T)$ ($R R^T = 1$). With
    $E = [2T(q), q]$ (4 x 4), $E^T E = |q|^2 1$ (for any q), so $16 T J T^T + q q^T = E\,\mathrm{diag}(4J, 1)E^T$
    and its inverse is $E\,\mathrm{diag}(J^{-1}/4, 1)E^T/|q|^4$. Equals the dense solve (tested).
    """
    E = jnp.concatenate([2.0 * quat_T(q), q[:, None]], axis=1)
    y = E.T @ x[3:]
    z = jnp.concatenate([0.25 * (J_inv @ y[:3]), y[3:]])
    return jnp.concatenate([x[:3] / m, (E @ z) / jnp.dot(q, q) ** 2])


def relative_state(y: ECIState, ep: ECIParams) -> FormationState:
    """The relative model's state $(p, v, q_a, \\omega)$ recovered from $(\\gamma, \\dot\\gamma)$."""
    prm = ep.model
    lk = leader_kinematics(y, prm)
    R = _R_l_i(y, prm, ep.raan, lk)
    p, x2 = jax.vmap(lambda a, b, c, d: _x2(R, lk, a, b, c, d))(y.p_i, y.q, y.p_i_dot, y.q_dot)
    return FormationState(nu=y.nu, q_l=y.q_l, w_l=y.w_l, p=p, v=x2[:, :3], q=y.q, w=x2[:, 3:], r_l=y.r_l,
                          v_l=y.v_l)


def relative_eci_vector_field(t, y: ECIState, args) -> ECIState:
    """diffrax-compatible $f(t, y, \\mathrm{args})$ with ``args = (ECIParams, inputs)``; ``inputs`` as in
    :func:`formation_jax.formation_vector_field`."""
    ep, inputs = args
    prm = ep.model
    lk = leader_kinematics(y, prm)
    R = _R_l_i(y, prm, ep.raan, lk)
    w_il_l = lk.frame_rate()
    ys = relative_state(y, ep)
    n = y.p_i.shape[0]
    if inputs is None:
        ef = jnp.zeros((n, 3), y.p_i.dtype)
        et = jnp.zeros((n, 3), y.p_i.dtype)
    else:
        ef, et = inputs(t, ys, lk, prm)
    k = QUATERNION_STABILIZATION

    def one(p_i, q, p_i_dot, q_dot, p, v, w, m, J, J_inv, force, torque, ballistic):
        gamma = jnp.concatenate([p_i, q])
        gamma_dot = jnp.concatenate([p_i_dot, q_dot])
        Jd = J_dagger(R, q)  # eq. 34 (corrected)
        Jd_dot = J_dagger_dot(R, q, w_il_l, q_dot)
        wl_fb = quat_rotate_inverse(q, lk.w_l)
        wl_dot_fb = quat_rotate_inverse(q, lk.w_l_dot)
        M = M_f(m, J)
        if lk.perturbed:
            C = C_6dof_rotating(lk.omega, m, w, wl_fb, J)
            D = D_6dof_rotating(lk.omega, lk.omega_dot, follower_radius(lk.r_l, p), m, prm.mu)
        else:
            C = C_6dof(lk.nu_dot, m, w, wl_fb, J)
            D = D_6dof(lk.nu_dot, lk.nu_ddot, follower_radius(lk.r_l, p), m)
        nn = n_6dof(lk.r_l, p, m, wl_fb, wl_dot_fb, J)
        # U + W: inputs, J2 and drag (LVLH), torques (follower body), as in the relative model
        F = force + m * follower_perturbation_acceleration(p, v, lk, ballistic, prm)
        tau = torque
        if prm.gravity_gradient:
            r_f_l = follower_position(lk.r_l, p)
            tau = tau + gravity_gradient_torque(quat_rotate_inverse(q, quat_rotate_inverse(y.q_l, r_f_l)), J,
                                                prm.mu)
        UW = jnp.concatenate([F, tau])
        # the term dropped by the seed's gamma' = J x2 (module docstring)
        Jd_b = jnp.concatenate([lk.transport(p), jnp.zeros(3, p.dtype)])
        Jd_b_dot = jnp.concatenate([lk.transport_rate(p, v), jnp.zeros(3, p.dtype)])
        n_b = -Jd.T @ (M @ Jd_b_dot + C @ Jd_b)
        rhs = Jd.T @ UW - C_gamma(Jd, Jd_dot, M, C) @ gamma_dot - D_gamma(Jd, D) @ gamma - n_gamma(Jd, nn) - n_b
        # the null direction [0; q] of M_gamma is fixed by the unit-norm constraint (Baumgarte-stabilised)
        q_t = jnp.concatenate([jnp.zeros(3, q.dtype), q])
        c = 0.5 * (jnp.dot(q, q) - 1.0)
        sigma = -jnp.dot(q_dot, q_dot) - 2.0 * k * jnp.dot(q, q_dot) - k * k * c
        gamma_ddot = solve_constrained(m, J_inv, q, rhs + q_t * sigma)  # = (M_gamma + q_t q_t^T)^{-1} (...)
        return gamma_ddot[:3], gamma_ddot[3:]

    p_i_ddot, q_ddot = jax.vmap(one)(
        y.p_i, y.q, y.p_i_dot, y.q_dot, ys.p, ys.v, ys.w, prm.m_f, prm.J_f, prm.J_f_inv, prm.force_lvlh + ef,
        prm.torque_fb + et, prm.ballistic)
    if prm.leader:
        return ECIState(nu=None, q_l=lk.q_l_dot, w_l=lk.w_l_state_dot, p_i=y.p_i_dot, q=y.q_dot, p_i_dot=p_i_ddot,
                        q_dot=q_ddot, r_l=y.v_l, v_l=lk.accel)
    return ECIState(nu=lk.nu_dot, q_l=lk.q_l_dot, w_l=lk.w_l_state_dot, p_i=y.p_i_dot, q=y.q_dot,
                    p_i_dot=p_i_ddot, q_dot=q_ddot)


def relative_eci_initial_state(sc: Scenario, ep: ECIParams) -> ECIState:
    """$\\gamma = [R_l^i p; q_a]$, $\\dot\\gamma = J x_2 + b$ at t = 0 from the scenario's relative state."""
    prm = ep.model
    y0 = initial_state(sc, prm)
    lk = leader_kinematics(y0, prm)
    R = _R_l_i(y0, prm, ep.raan, lk)
    p_i = y0.p @ R.T
    p_i_dot = (y0.v + lk.transport(y0.p)) @ R.T
    q_dot = jnp.einsum("nij,nj->ni", quat_T(y0.q), y0.w)
    return ECIState(nu=y0.nu, q_l=y0.q_l, w_l=y0.w_l, p_i=p_i, q=y0.q, p_i_dot=p_i_dot, q_dot=q_dot, r_l=y0.r_l,
                    v_l=y0.v_l)


def solve_relative_eci(sc: Scenario, prm: ModelParams, inputs, **integrate_kwargs) -> Trajectory:
    """Integrate the ECI form (called by :func:`formation_jax.simulate` when ``model = "relative-eci"``)."""

    ep = ECIParams(model=prm, raan=sc.orbit.raan_rad)
    sol = integrate(sc, relative_eci_vector_field, relative_eci_initial_state(sc, ep), (ep, inputs),
                    t1=sc.simulation.duration_s, ts=output_times(sc), flatten=prm.leader,
                    separation=_relative_motion, flight=ECI_HOOKS, **integrate_kwargs)
    sol, flight = split_flight(sc, sol)
    ys = jax.vmap(lambda y: relative_state(y, ep))(sol.ys)
    nu, r_l, v_l, omega_l, w_l = leader_track(sc, prm, ys)
    return Trajectory(
        t=sol.ts, p=ys.p, v=ys.v, q=quat_canonical(ys.q), w=ys.w, nu=nu, q_l=quat_canonical(sol.ys.q_l),
        w_l=w_l, r_l=r_l, v_l=v_l, omega_l=omega_l, q_norm=jnp.linalg.norm(sol.ys.q, axis=-1), stats=sol.stats,
        result=result_code(sol), **trajectory_fields(sol, sc.followers.count), **flight)


def _view(y: ECIState, ep: ECIParams):
    """What the vector field gives its ``inputs`` (the flight software's view, :class:`formation_jax._flight.loop.
    Loop`): the relative state, the leader kinematics, the relative model's parameters."""
    return relative_state(y, ep), leader_kinematics(y, ep.model), ep.model


def _kick(y: ECIState, dv_lvlh, ep: ECIParams):
    r"""An impulse: $\dot p^i$ changed by $R_l^i\,\Delta v$ (the relative velocity seen in LVLH changes by
    $\Delta v$, LVLH's own motion does not)."""
    R = _R_l_i(y, ep.model, ep.raan, leader_kinematics(y, ep.model))
    return eqx.tree_at(lambda y: y.p_i_dot, y, y.p_i_dot + dv_lvlh @ R.T)


ECI_HOOKS = (_view, _kick, lambda ep: ep.model)
"""The ECI form's hooks of the flight-software loop (:func:`formation_jax._solve.integrate.integrate`)."""


def _relative_motion(y: ECIState):
    """The followers' positions relative to the leader and their rates (ECI components)."""
    return y.p_i, y.p_i_dot
