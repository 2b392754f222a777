r"""The absolute formation engine: the leader and every follower as free rigid bodies, seed 000 eq. (64).

``[simulation] model = "absolute"``. Each spacecraft obeys $M_i \dot V_i + C_i V_i = F_i$ (eq. 59) in the
form chosen by ``[simulation] form``, and the stacked formation equation $M \dot V + C V = F$ (eqs. 60-64)
gives all accelerations at once. M is block diagonal and each block is $M_o = T^T M_c T$ (eq. 30), so eq. 64 is
solved block by block as $\dot V_i = T^{-1} M_c^{-1} T^{-T} (F_i - C_i V_i)$ with $T^{-1} = T(-r_{c/o})$ and the
precomputed $J_c^{-1}$: the same result as the LU solve of
:func:`formation_jax._models.absolute.rigid_body.formation_acceleration` (tested) without a linear solve per body and
step.

| form | point | derivative, components | $M_i$ | $C_i$ |
| --- | --- | --- | --- | --- |
| 1 | centre of mass c | inertial, ECI | eq. 10 | $C_1^{ss}$ (eq. 52, corrected) |
| 2 | centre of mass c | body, body | eq. 10 | $C_2^{ss}$ (eq. 54, corrected) |
| 3 | body point o | inertial, ECI | eq. 31 | $C_3^{ss}$ (eq. 30 with $C_1^{ss}$) |
| 4 | body point o | body, body | eq. 31 | $C_4^{ss}$ (eq. 55, corrected) |

In forms 3 and 4 the point o of each spacecraft is its ``reference_point_body_m`` $= r_{o/c}$ (body
components, relative to the centre of mass), so $r_{c/o} = -$ ``reference_point_body_m``; the spatial force
at the centre of mass is moved to o by $F_o = T^T F_c$ (eq. 27). Forms 1 and 2 ignore the reference point.

**State** (:class:`AbsoluteState`). Encke-style, every body (the leader first) is carried relative to a
reference point K that falls freely under point-mass gravity and starts at the leader's centre of mass (so K
*is* the leader's Keplerian centre of mass, integrated): K's ECI position and velocity $r_k$, $v_k$; per body
the ECI offset of its point (c or o) from K, $d = r_o - r_k$, that point's velocity relative to K,
$u = v_o - v_k$, and $q_{i,b}$, $\omega_{i,b}$. $u$ and $\omega$ are in ECI components for forms 1 and 3
and in the body's own components for forms 2 and 4 (whose state then integrates body derivatives, eq. 18).
In the frame that translates with K (non-rotating, acceleration $g(r_k)$) each body's equation keeps its form
with the d'Alembert force $-m\,g(r_k)$ at its centre of mass, so the force is a gravity *difference*,
evaluated without cancellation. This keeps the relative motion to the precision of the relative model where
absolute ECI states would lose about seven digits, and it removes a cancellation specific to forms 3 and 4:
about an offset point o the torque of a ~1 kN gravity force, $r_{c/o} \times f$, and (in body components) the
term $m [r_{c/o}][\omega] v_o$ with $|v_o| = 7.6$ km/s are many orders of magnitude larger than the net
torque about the centre of mass; with the leader in ECI their rounding alone made the relative attitude drift
by 6e-5 rad per orbit (seed scenario, $|r_{c/o}| = 0.6$ m), and form 4 took 20 times the steps.

**External actions**, as in the relative model (``shared/spec/conventions.md``): the leader's centre of mass
under point-mass gravity only (a Keplerian orbit), torque-free (``attitude_mode = "free"``) or held in LVLH
(``"lvlh"``: the leader's rotation is prescribed, $\omega_{i,lb} = h/r^2$ with $h = r_{l,c} \times v_{l,c}$,
and its block of eq. 64 carries the holding torque, so only its linear rows are solved);
each follower under point-mass gravity, J2 and drag at its centre of mass, the constant LVLH force (rotated
with the leader's LVLH frame), the constant body torque, gravity-gradient torque when enabled, and the inputs
of a controller (called with the relative state, as in the relative model).

The trajectory is reported in the relative coordinates of the relative model (the centres of mass, LVLH,
$q_{lb,fb}$, $\omega^{fb}_{lb,fb}$), so the CSV has the same meaning for every model.

Reference: seed 000 (Ploen, Hadaegh, Scharf), eqs. 10, 17-18, 23, 27, 31, 36, 41, 52-55, 59-64.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._io.trajectory import Trajectory
from ..._math.linalg import cross
from ..._math.quaternion import (
    quat_canonical,
    quat_conjugate,
    quat_derivative,
    quat_from_matrix,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
    quat_to_matrix,
)
from ..._orbit.kepler import elements_to_eci, frame_transport, lvlh_matrix, true_anomaly_from_eci
from ..._orbit.leader import E_Z, OsculatingFrame
from ..._perturbations.gravity_gradient import gravity_gradient_torque
from ..._solve.closest_approach import trajectory_fields
from ..._solve.integrate import integrate, split_flight
from ..._solve.ode import output_times, result_code
from ..relative.dynamics import (
    QUATERNION_STABILIZATION,
    FormationState,
    LeaderKinematics,
    ModelParams,
    initial_leader_rate,
    unwrap_true_anomaly,
)
from ..relative.rotation import leader_angular_acceleration_free
from .rigid_body import (
    coriolis_c1_ss,
    coriolis_c2_ss,
    coriolis_c3_ss,
    coriolis_c4_ss,
    force_com_to_point,
    spatial_inertia_com,
    spatial_inertia_point,
)

if TYPE_CHECKING:  # the physics reads a scenario's fields; it does not import the file format
    from ..._scenario import Scenario

CORIOLIS = {1: coriolis_c1_ss, 2: coriolis_c2_ss, 3: coriolis_c3_ss, 4: coriolis_c4_ss}
"""The Coriolis dyadic used for each form: the skew-symmetric choices of seed 000 (corrected, see
:mod:`formation_jax._models.absolute.rigid_body.coriolis`). Every admissible choice gives the same product $C V$."""


class AbsoluteState(eqx.Module):
    """ODE state of the absolute model (see the module docstring for frames and components).

    ``r_k``, ``v_k`` (3): the freely falling reference point K in ECI (it starts at the leader's centre of mass).
    Per body, leader first (N = n + 1, .): ``d`` the ECI offset of the body's point from K, ``u`` its rate,
    ``q`` $q_{i,b}$, ``w`` $\\omega_{i,b}$.
    """

    r_k: Float[Array, 3]
    v_k: Float[Array, 3]
    d: Float[Array, "N 3"]
    u: Float[Array, "N 3"]
    q: Float[Array, "N 4"]
    w: Float[Array, "N 3"]


class AbsoluteParams(eqx.Module):
    """The relative model's :class:`ModelParams` (perturbations, inputs, follower properties), the node, and per
    body (leader first) mass, inertia and the point $r_{c/o}$ (body components; zero for forms 1 and 2)."""

    model: ModelParams
    raan: Float[Array, ""]
    m: Float[Array, " N"]
    J: Float[Array, "N 3 3"]
    J_inv: Float[Array, "N 3 3"]
    r_c_o: Float[Array, "N 3"]
    form: int = eqx.field(static=True)

    @property
    def inertial(self) -> bool:
        """Forms 1 and 3 integrate inertial derivatives in ECI components; 2 and 4 body derivatives."""
        return self.form in (1, 3)


def gravity_difference(r_k: Float[Array, 3], d: Float[Array, 3], mu: float) -> Float[Array, 3]:
    r"""$g(r_k + d) - g(r_k)$ for point-mass gravity $g(r) = -\mu r/|r|^3$, without cancellation.

    $= -\mu d/r^3 + \mu (1/r_k^3 - 1/r^3) r_k$, $r = |r_k + d|$, with $r - r_k = (2 r_k\cdot d + |d|^2)/(r + r_k)$.
    """
    r_vec = r_k + d
    rk = jnp.sqrt(jnp.sum(r_k * r_k))
    r = jnp.sqrt(jnp.sum(r_vec * r_vec))
    dr = (2.0 * jnp.dot(r_k, d) + jnp.dot(d, d)) / (r + rk)
    inv3_diff = dr * (r * r + r * rk + rk * rk) / (rk**3 * r**3)  # 1/rk^3 - 1/r^3
    return -mu / r**3 * d + mu * inv3_diff * r_k


class _Bodies(eqx.Module):
    """Every body's centre of mass relative to K and its attitude and rate, ECI components, at one instant."""

    d_c: Float[Array, "N 3"]  # r_c - r_k
    u_c: Float[Array, "N 3"]  # v_c - v_k
    R: Float[Array, "N 3 3"]  # R^i_b
    w_eci: Float[Array, "N 3"]


def _bodies(y: AbsoluteState, ap: AbsoluteParams) -> _Bodies:
    R = quat_to_matrix(quat_normalize(y.q))
    if ap.inertial:
        w_eci, u_o = y.w, y.u
    else:
        w_eci = jnp.einsum("nij,nj->ni", R, y.w)
        u_o = jnp.einsum("nij,nj->ni", R, y.u)
    rc = jnp.einsum("nij,nj->ni", R, ap.r_c_o)
    return _Bodies(d_c=y.d + rc, u_c=u_o + cross(w_eci, rc), R=R, w_eci=w_eci)  # eq. 24


class _Leader(eqx.Module):
    """The leader's centre of mass, its LVLH frame and its angular acceleration (ECI components)."""

    r_c: Float[Array, 3]
    v_c: Float[Array, 3]
    R_i_l: Float[Array, "3 3"]  # rows e_r, e_theta, e_h: ECI -> LVLH components
    nu_dot: Float[Array, ""]
    w_dot_eci: Float[Array, 3]  # free: Euler's equation; lvlh: the prescribed rate
    torque_b: Float[Array, 3]  # the leader's external torque, body components (gravity gradient when perturbed)
    frame: OsculatingFrame | None  # the perturbed leader's osculating frame (None: Keplerian leader)


def _leader(y: AbsoluteState, b: _Bodies, ap: AbsoluteParams) -> _Leader:
    prm = ap.model
    r_c = y.r_k + b.d_c[0]
    v_c = y.v_k + b.u_c[0]
    w = b.w_eci[0]
    tau = jnp.zeros_like(w)
    if prm.leader and prm.gravity_gradient and prm.attitude_mode == "free":
        tau = gravity_gradient_torque(b.R[0].T @ r_c, prm.J_l, prm.mu)
    if prm.leader:  # the osculating frame and its rates (conventions.md, "The perturbed leader")
        fr = prm.leader_frame(r_c, v_c)
        R_i_l, nu_dot = fr.R_i_l, fr.omega[2]
        w_dot_held = R_i_l.T @ fr.omega_dot  # omega_{i,lb} = omega_l: ECI components of its rate
    else:
        fr = None
        r2 = jnp.sum(r_c * r_c)
        h = cross(r_c, v_c)
        R_i_l = lvlh_matrix(r_c, v_c)
        nu_dot = jnp.sqrt(jnp.sum(h * h)) / r2
        # held in LVLH: omega_{i,lb} = omega_{i,l} = h / r^2, whose rate is -2 (r . v) / r^2 omega_{i,l}
        w_dot_held = -2.0 * jnp.dot(r_c, v_c) / r2 * (h / r2)
    if prm.attitude_mode == "free":
        w_b = b.R[0].T @ w
        if prm.leader:
            w_dot = b.R[0] @ (prm.J_l_inv @ (tau - cross(w_b, prm.J_l @ w_b)))  # body -> ECI
        else:
            w_dot = b.R[0] @ leader_angular_acceleration_free(w_b, prm.J_l, prm.J_l_inv)  # body -> ECI
    else:
        w_dot = w_dot_held
    return _Leader(r_c=r_c, v_c=v_c, R_i_l=R_i_l, nu_dot=nu_dot, w_dot_eci=w_dot, torque_b=tau, frame=fr)


def _nu(R_i_l, raan, argp):
    """True anomaly (in (-pi, pi]) from the LVLH frame: the argument of latitude minus the argument of perigee."""
    node = jnp.stack([jnp.cos(raan), jnp.sin(raan), jnp.zeros_like(raan)])
    e_r, e_h = R_i_l[0], R_i_l[2]
    u = jnp.arctan2(jnp.dot(e_r, cross(e_h, node)), jnp.dot(e_r, node))
    nu = u - argp
    return jnp.arctan2(jnp.sin(nu), jnp.cos(nu))


def _relative(y: AbsoluteState, b: _Bodies, L: _Leader, ap: AbsoluteParams):
    prm = ap.model
    p = (b.d_c[1:] - b.d_c[0]) @ L.R_i_l.T
    dv = (b.u_c[1:] - b.u_c[0]) @ L.R_i_l.T
    q_i_lb = y.q[0]
    q_a = quat_multiply(quat_conjugate(q_i_lb)[None, :], y.q[1:])
    w_l_lb = b.R[0].T @ b.w_eci[0]
    w_f_fb = jnp.einsum("nji,nj->ni", b.R[1:], b.w_eci[1:])
    w = w_f_fb - quat_rotate_inverse(q_a, w_l_lb[None, :])
    q_l_lb = quat_multiply(quat_conjugate(quat_from_matrix(L.R_i_l.T)), q_i_lb)
    r = jnp.sqrt(jnp.sum(L.r_c * L.r_c))
    r_dot = jnp.dot(L.r_c, L.v_c) / r
    common = dict(r_l=r, r_l_dot=r_dot, k_l=L.R_i_l[:, 2], w_l=w_l_lb, w_l_dot=b.R[0].T @ L.w_dot_eci,
                  q_l_dot=jnp.zeros_like(q_i_lb), w_l_state_dot=jnp.zeros_like(w_l_lb))
    if prm.leader:
        fr = L.frame
        lk = LeaderKinematics(nu_dot=fr.omega[2], nu_ddot=fr.omega_dot[2], omega=fr.omega, omega_dot=fr.omega_dot,
                              R_i_l=fr.R_i_l, a_pert=fr.a_pert, accel=fr.accel, **common)
        nu = true_anomaly_from_eci(L.r_c, L.v_c, prm.mu)
    else:
        lk = LeaderKinematics(nu_dot=L.nu_dot, nu_ddot=-2.0 * r_dot * L.nu_dot / r, **common)
        nu = _nu(L.R_i_l, ap.raan, prm.argp)
    v = dv - lk.transport(p)
    ys = FormationState(nu=nu, q_l=q_l_lb, w_l=w_l_lb, p=p, v=v, q=q_a, w=w, r_l=L.r_c, v_l=L.v_c)
    return ys, lk


def relative_state(y: AbsoluteState, ap: AbsoluteParams) -> tuple[FormationState, LeaderKinematics]:
    """The relative model's state and leader kinematics at an absolute state (conventions.md).

    $p = R_i^l (r_{f,c} - r_{l,c})$, $v = R_i^l (v_{f,c} - v_{l,c}) - \\dot\\nu e_h \\times p$,
    $q_{lb,fb} = \\bar q_{i,lb} * q_{i,fb}$, $\\omega = \\omega^{fb}_{i,fb} - R^{fb}_{lb}\\omega^{lb}_{i,lb}$, with the
    LVLH frame and $\\dot\\nu = |h|/r^2$ of the leader's centre of mass.
    """
    b = _bodies(y, ap)
    return _relative(y, b, _leader(y, b, ap), ap)


def _body_model(form: int, m, J_b, r_c_o_b, R, w, v):
    """$M_i$, $C_i$ and $V_i$ of one body in the form's components (ECI for forms 1, 3; body for 2, 4)."""
    if form in (1, 3):
        J, r = R @ J_b @ R.T, R @ r_c_o_b
    else:
        J, r = J_b, r_c_o_b
    if form in (1, 2):
        M = spatial_inertia_com(m, J)  # eq. 10
        C = CORIOLIS[form](m, J, w)
    else:
        M = spatial_inertia_point(m, J, r)  # eq. 31
        C = CORIOLIS[form](m, J, r, w)
    return M, C, jnp.concatenate([w, v])


def spatial_solve(J_inv, m, r_c_o, x):
    r"""$M^{-1} x$ for the spatial inertia $M = T^T M_c T$ about o (eq. 30; $M_c$ for $r_{c/o} = 0$).

    $M^{-1} = T^{-1} M_c^{-1} T^{-T}$ with $T^{-1} = T(-r_{c/o})$ (eq. 28) and $M_c^{-1} = \mathrm{diag}(J_c^{-1},
    1/m)$: $\dot\omega = J_c^{-1}(x_1 - r_{c/o}\times x_2)$, $a = r_{c/o}\times\dot\omega + x_2/m$. All in one
    set of components (those of ``J_inv`` and ``r_c_o``).
    """
    w_dot = J_inv @ (x[:3] - cross(r_c_o, x[3:]))
    return jnp.concatenate([w_dot, cross(r_c_o, w_dot) + x[3:] / m])


def _to_point_and_components(ap: AbsoluteParams, R, r_c_o_b, F_c_eci):
    """The spatial force about the body's point (eq. 27 for forms 3, 4) in the form's components.

    The transfer uses the same components of $r_{c/o}$ as $M_i$ and $C_i$, so that the torque about the centre
    of mass is exactly the one applied (a gravity force of ~1 kN at 0.5 m is a ~500 N m torque about o)."""
    if ap.inertial:
        F, r = F_c_eci, R @ r_c_o_b
    else:
        F, r = jnp.concatenate([R.T @ F_c_eci[:3], R.T @ F_c_eci[3:]]), r_c_o_b
    return force_com_to_point(r, F) if ap.form in (3, 4) else F  # F_o = T^T F_c


def absolute_vector_field(t, y: AbsoluteState, args) -> AbsoluteState:
    """diffrax-compatible $f(t, y, \\mathrm{args})$ with ``args = (AbsoluteParams, inputs)``; ``inputs`` as in
    :func:`formation_jax.formation_vector_field` (None, or a controller called with the relative state)."""
    ap, inputs = args
    prm = ap.model
    mu = prm.mu
    b = _bodies(y, ap)
    L = _leader(y, b, ap)
    n = y.d.shape[0] - 1
    if inputs is None:
        extra_force = jnp.zeros((n, 3), y.d.dtype)
        extra_torque = jnp.zeros((n, 3), y.d.dtype)
    else:
        ys, lk = _relative(y, b, L, ap)
        extra_force, extra_torque = inputs(t, ys, lk, prm)

    # forces at the centres of mass (ECI) in the frame falling with K: gravity differences, then the perturbations
    # (on the followers; on the leader too when perturbed, else its orbit is Keplerian) and the followers' inputs
    a = jax.vmap(lambda dd: gravity_difference(y.r_k, dd, mu))(b.d_c)
    r_c = y.r_k + b.d_c
    v_c = y.v_k + b.u_c
    k = jnp.array(E_Z, dtype=y.d.dtype)  # the Earth's spin axis in ECI
    a_p = jax.vmap(lambda r, v, bc: prm.perturbation(r, v, k, bc))(r_c[1:], v_c[1:], prm.ballistic)
    if prm.leader:
        a_p = jnp.concatenate([prm.perturbation(r_c[0], v_c[0], k, prm.ballistic_l)[None], a_p])
    else:
        a_p = jnp.concatenate([jnp.zeros_like(a[:1]), a_p])
    f = ap.m[:, None] * (a + a_p)
    f = f.at[1:].add((prm.force_lvlh + extra_force) @ L.R_i_l)  # LVLH -> ECI components
    tau_fb = prm.torque_fb + extra_torque
    if prm.gravity_gradient:
        r_fb = jnp.einsum("nji,nj->ni", b.R[1:], r_c[1:])
        tau_fb = tau_fb + gravity_gradient_torque(r_fb, prm.J_f, mu)
    tau = jnp.concatenate([(b.R[0] @ L.torque_b)[None], jnp.einsum("nij,nj->ni", b.R[1:], tau_fb)])
    F_c = jnp.concatenate([tau, f], axis=-1)

    # eq. 64 for the N = n + 1 bodies, leader first
    F_i = jax.vmap(lambda R, r, F: _to_point_and_components(ap, R, r, F))(b.R, ap.r_c_o, F_c)
    M_i, C_i, V_i = jax.vmap(lambda m, J, r, R, w, v: _body_model(ap.form, m, J, r, R, w, v))(
        ap.m, ap.J, ap.r_c_o, b.R, y.w, y.u)
    if ap.inertial:  # J_c^{-1} and r_{c/o} in the form's components
        J_inv = jnp.einsum("nij,njk,nlk->nil", b.R, ap.J_inv, b.R)
        r_c_o = jnp.einsum("nij,nj->ni", b.R, ap.r_c_o)
    else:
        J_inv, r_c_o = ap.J_inv, ap.r_c_o
    V_dot = jax.vmap(spatial_solve)(J_inv, ap.m, r_c_o, F_i - jnp.einsum("nij,nj->ni", C_i, V_i))  # eq. 64
    if prm.attitude_mode == "lvlh":
        # The leader's rotation is prescribed: its block of eq. 64 then has a holding torque in F_1, and only
        # the linear rows, M_21 w_dot + M_22 a = f - (C V)_2 with M_22 = m 1, determine a.
        w_dot_p = L.w_dot_eci if ap.inertial else b.R[0].T @ L.w_dot_eci  # body and inertial rates agree
        a_l = (F_i[0, 3:] - (C_i[0] @ V_i[0])[3:] - M_i[0, 3:, :3] @ w_dot_p) / ap.m[0]
        V_dot = V_dot.at[0].set(jnp.concatenate([w_dot_p, a_l]))

    # kinematics
    if ap.inertial:
        d_dot = y.u
        w_b = jnp.einsum("nji,nj->ni", b.R, y.w)
    else:
        d_dot = jnp.einsum("nij,nj->ni", b.R, y.u)
        w_b = y.w
    return AbsoluteState(
        r_k=y.v_k, v_k=-mu * y.r_k / jnp.sum(y.r_k * y.r_k) ** 1.5, d=d_dot, u=V_dot[:, 3:],
        q=quat_derivative(y.q, w_b, QUATERNION_STABILIZATION), w=V_dot[:, :3])


def _q_i_l(raan, inc, u):
    r"""$q_{i,l}$ with $R(q_{i,l}) = R^i_l = R_z(\Omega)^T R_x(i)^T R_z(u)^T$ (elementary active rotations)."""
    z = jnp.zeros_like(u)

    def qz(a):
        return jnp.stack([jnp.cos(a / 2), z, z, jnp.sin(a / 2)])

    qx = jnp.stack([jnp.cos(inc / 2), jnp.sin(inc / 2), z, z])
    return quat_multiply(quat_multiply(qz(raan), qx), qz(u))


def _transport(omega, p, perturbed: bool):
    """$\\omega_l\\times p$ (LVLH); the Keplerian leader's $\\dot\\nu e_h\\times p$ as the relative model writes it."""
    return cross(omega, p) if perturbed else frame_transport(omega[2], p)


def absolute_initial_state(sc: Scenario, ap: AbsoluteParams) -> AbsoluteState:
    """The absolute state at t = 0 from the scenario's orbit elements and relative initial state."""
    o, f = sc.orbit, sc.followers
    r_lc, v_lc = elements_to_eci(o.semi_major_axis_m, o.eccentricity, o.inclination_rad, o.raan_rad,
                                 o.arg_perigee_rad, o.true_anomaly_rad)
    omega, w_l_lb = initial_leader_rate(sc, ap.model)
    q_i_l = _q_i_l(o.raan_rad, o.inclination_rad, o.arg_perigee_rad + o.true_anomaly_rad)
    q_i_lb = quat_multiply(q_i_l, sc.leader.attitude)
    # centres of mass relative to K (= the leader's centre of mass at t = 0), ECI
    p, v = f.position_m, f.velocity_m_s
    d_c = jnp.concatenate([jnp.zeros((1, 3), p.dtype), quat_rotate(q_i_l[None, :], p)])
    u_c = jnp.concatenate([jnp.zeros((1, 3), p.dtype),
                           quat_rotate(q_i_l[None, :], v + _transport(omega, p, ap.model.leader))])
    q = jnp.concatenate([q_i_lb[None], quat_multiply(q_i_lb[None, :], f.attitude)])
    w_b = jnp.concatenate([w_l_lb[None], f.angular_velocity_rad_s + quat_rotate_inverse(f.attitude, w_l_lb[None, :])])
    R = quat_to_matrix(q)
    w_eci = jnp.einsum("nij,nj->ni", R, w_b)
    rc = jnp.einsum("nij,nj->ni", R, ap.r_c_o)
    d_o = d_c - rc
    u_o = u_c - cross(w_eci, rc)  # eq. 24
    if ap.inertial:
        u, w = u_o, w_eci
    else:
        u, w = jnp.einsum("nji,nj->ni", R, u_o), w_b
    return AbsoluteState(r_k=r_lc, v_k=v_lc, d=d_o, u=u, q=q, w=w)


def solve_absolute(sc: Scenario, ap: AbsoluteParams, inputs, **integrate_kwargs) -> Trajectory:
    """Integrate the absolute model (called by :func:`formation_jax.simulate` when ``model = "absolute"``, with
    ``ap`` from :func:`formation_jax._models.params.absolute_params`) and convert the output to the relative
    coordinates of :class:`Trajectory`."""
    sol = integrate(sc, absolute_vector_field, absolute_initial_state(sc, ap), (ap, inputs),
                    t1=sc.simulation.duration_s, ts=output_times(sc), flatten=ap.model.leader,
                    separation=jax.tree_util.Partial(_relative_motion, ap=ap),  # ap a leaf, not a closure
                    separation_linear=False, flight=ABSOLUTE_HOOKS, **integrate_kwargs)
    sol, flight = split_flight(sc, sol)
    ys, lks = jax.vmap(lambda y: relative_state(y, ap))(sol.ys)
    nu = unwrap_true_anomaly(ys.nu, sc.orbit.true_anomaly_rad)
    return Trajectory(
        t=sol.ts, p=ys.p, v=ys.v, q=quat_canonical(ys.q), w=ys.w, nu=nu, q_l=quat_canonical(ys.q_l),
        w_l=ys.w_l, r_l=ys.r_l, v_l=ys.v_l, omega_l=jax.vmap(LeaderKinematics.frame_rate)(lks),
        q_norm=jnp.linalg.norm(sol.ys.q[:, 1:], axis=-1), stats=sol.stats,
        result=result_code(sol), **trajectory_fields(sol, sc.followers.count), **flight)


def _view(y: AbsoluteState, ap: AbsoluteParams):
    """What the vector field gives its ``inputs`` (the flight software's view, :class:`formation_jax._flight.loop.
    Loop`): the relative state, the leader kinematics, the relative model's parameters."""
    ys, lk = relative_state(y, ap)
    return ys, lk, ap.model


def _kick(y: AbsoluteState, dv_lvlh, ap: AbsoluteParams):
    r"""An impulse on each follower's centre of mass: its velocity, and so its body point's (the rate is unchanged:
    eq. 24), changed by $R_l^i\,\Delta v$ (ECI; body components in forms 2 and 4)."""
    b = _bodies(y, ap)
    dv_eci = dv_lvlh @ _leader(y, b, ap).R_i_l  # LVLH -> ECI components
    if not ap.inertial:
        dv_eci = jnp.einsum("nji,nj->ni", b.R[1:], dv_eci)  # ECI -> body
    return eqx.tree_at(lambda y: y.u, y, y.u.at[1:].add(dv_eci))


ABSOLUTE_HOOKS = (_view, _kick, lambda ap: ap.model)
"""The absolute model's hooks of the flight-software loop (:func:`formation_jax._solve.integrate.integrate`)."""


def _relative_motion(y: AbsoluteState, *, ap: AbsoluteParams):
    """The followers' centres of mass relative to the leader's and their rates (LVLH, v = dp/dt seen there): a
    nonlinear function of the state (the attitudes place the centres of mass)."""
    ys, _ = relative_state(y, ap)
    return ys.p, ys.v
