r"""The formation vector field $f(t, y, \mathrm{args})$: one leader and all its followers in one ODE.

State :class:`FormationState`: the leader's true anomaly $\nu$ (Keplerian leader) or its ECI position and
velocity $r_l$, $v_l$ (``perturbations.leader``: J2 and drag on the leader too, :mod:`formation_jax._orbit.leader`), its
attitude $q_{l,lb}$ and body rate $\omega^{lb}_{i,lb}$ (integrated when ``attitude_mode = "free"``, held when
``"lvlh"``), and for each follower (leading follower axis) the relative state of seed 002 eqs. (30)-(31): $p$,
$\dot p$ (LVLH), $q_a = q_{lb,fb}$ and $\omega = \omega^{fb}_{lb,fb}$.

With a perturbed leader, LVLH is the leader's osculating frame rotating at $\omega_l$ (not $\dot\nu e_h$):
eq. (19) becomes $\ddot p = \Delta g - 2\omega_l\times\dot p - \dot\omega_l\times p
- \omega_l\times(\omega_l\times p) + (a_{p,f} - a_{p,l}) + F_a/m_f$
(:func:`formation_jax._models.relative.translation.relative_acceleration_rotating`), the perturbations entering as their
difference; the rotation equations are unchanged (they see the leader through $\omega^{lb}_{i,lb}$).

The right-hand side is written with products only (no matrices built, no linear solves: $J^{-1}$ is
precomputed in :class:`ModelParams`); it equals the seed's matrix form
(:func:`formation_jax._models.relative.matrices.model_6dof`), which the tests check.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..._constants import MU_EARTH
from ..._math.linalg import cross
from ..._math.quaternion import quat_derivative, quat_rotate_inverse
from ..._orbit.kepler import (
    e_h_cross,
    eci_z_in_lvlh,
    elements_to_eci,
    frame_transport,
    keplerian_rates,
    semi_latus_rectum,
    true_anomaly_from_eci,
    true_anomaly_rate,
)
from ..._orbit.leader import E_Z, osculating_frame
from ..._perturbations.acceleration import perturbing_acceleration
from ..._perturbations.gravity_gradient import gravity_gradient_torque
from .rotation import leader_angular_acceleration_free, relative_angular_acceleration
from .translation import follower_position, relative_acceleration, relative_acceleration_rotating

if TYPE_CHECKING:  # the physics reads a scenario's fields; it does not import the file format
    from ..._scenario import Scenario

QUATERNION_STABILIZATION = 0.01
r"""Gain k [1/s] of the norm-stabilising term $\tfrac{k}{2}(1 - |q|^2) q$ added to every quaternion
kinematics (zero on the unit sphere)."""


class FormationState(eqx.Module):
    """ODE state. Leader: ``nu`` () the true anomaly of a Keplerian leader, or ``r_l``, ``v_l`` (3) its ECI
    position and velocity when perturbed (the other is None); ``q_l`` $q_{l,lb}$ (4), ``w_l``
    $\\omega^{lb}_{i,lb}$ (3). Followers (n, .): ``p``, ``v`` (LVLH), ``q`` $q_{lb,fb}$, ``w``
    $\\omega^{fb}_{lb,fb}$."""

    nu: Float[Array, ""] | None
    q_l: Float[Array, 4]
    w_l: Float[Array, 3]
    p: Float[Array, "n 3"]
    v: Float[Array, "n 3"]
    q: Float[Array, "n 4"]
    w: Float[Array, "n 3"]
    r_l: Float[Array, 3] | None = None
    v_l: Float[Array, 3] | None = None


class ModelParams(eqx.Module):
    """Everything the vector field needs, derived once from a scenario (differentiably) by
    :func:`formation_jax._models.params.model_params`."""

    p_orbit: Float[Array, ""]
    e: Float[Array, ""]
    inc: Float[Array, ""]
    argp: Float[Array, ""]
    J_l: Float[Array, "3 3"]
    J_l_inv: Float[Array, "3 3"]
    m_f: Float[Array, " n"]
    J_f: Float[Array, "n 3 3"]
    J_f_inv: Float[Array, "n 3 3"]
    force_lvlh: Float[Array, "n 3"]
    torque_fb: Float[Array, "n 3"]
    ballistic: Float[Array, " n"]
    ballistic_l: Float[Array, ""]
    attitude_mode: str = eqx.field(static=True)
    j2: bool = eqx.field(static=True)
    drag: bool = eqx.field(static=True)
    atmosphere: str = eqx.field(static=True)
    gravity_gradient: bool = eqx.field(static=True)
    leader: bool = eqx.field(static=True, default=False)
    mu: float = eqx.field(static=True, default=MU_EARTH)

    def perturbation(self, r, v, k, ballistic):
        """The enabled perturbing accelerations (J2, drag) at ``r``, ``v`` with spin axis ``k``."""
        return perturbing_acceleration(r, v, k, ballistic, j2=self.j2, drag=self.drag, atmosphere=self.atmosphere,
                                       mu=self.mu)

    def leader_frame(self, r_l, v_l):
        """The perturbed leader's osculating frame at ECI ``r_l``, ``v_l`` (:mod:`formation_jax._orbit.leader`)."""
        k = jnp.asarray(E_Z, dtype=r_l.dtype)
        return osculating_frame(r_l, v_l, lambda r, v: self.perturbation(r, v, k, self.ballistic_l), self.mu)


class LeaderKinematics(eqx.Module):
    """Leader orbit and attitude quantities at one instant.

    For a perturbed leader (``perturbations.leader``) ``omega``, ``omega_dot`` hold the osculating LVLH frame's
    angular velocity and acceleration (LVLH components), ``R_i_l`` the frame, ``a_pert`` the leader's perturbing
    acceleration (LVLH) and ``accel`` its total ECI acceleration; ``nu_dot``, ``nu_ddot`` are then
    $\\omega_z$ and $\\dot\\omega_z$. For the Keplerian leader these are None and the frame turns at
    $\\dot\\nu e_h$."""

    r_l: Float[Array, ""]
    r_l_dot: Float[Array, ""]
    nu_dot: Float[Array, ""]
    nu_ddot: Float[Array, ""]
    k_l: Float[Array, 3]  # ECI z axis in LVLH components
    w_l: Float[Array, 3]  # omega^{lb}_{i,lb}
    w_l_dot: Float[Array, 3]  # its rate
    q_l_dot: Float[Array, 4]
    w_l_state_dot: Float[Array, 3]
    omega: Float[Array, 3] | None = None
    omega_dot: Float[Array, 3] | None = None
    R_i_l: Float[Array, "3 3"] | None = None
    a_pert: Float[Array, 3] | None = None
    accel: Float[Array, 3] | None = None

    @property
    def perturbed(self) -> bool:
        return self.omega is not None

    def frame_rate(self):
        """$\\omega_l$ (LVLH components): $\\dot\\nu e_h$ for a Keplerian leader."""
        if self.perturbed:
            return self.omega
        z = jnp.zeros_like(self.nu_dot)
        return jnp.stack([z, z, self.nu_dot])

    def transport(self, p):
        """$\\omega_l\\times p$: the velocity LVLH's rotation gives a point at ``p`` (LVLH components)."""
        if self.perturbed:
            return cross(self.omega, p)
        return frame_transport(self.nu_dot, p)

    def transport_rate(self, p, v):
        """$\\tfrac{d}{dt}(\\omega_l\\times p) = \\dot\\omega_l\\times p + \\omega_l\\times v$ (v = dp/dt seen
        in LVLH)."""
        if self.perturbed:
            return cross(self.omega_dot, p) + cross(self.omega, v)
        return e_h_cross(self.nu_ddot * p + self.nu_dot * v)

    def relative_acceleration(self, p, v, force_over_mass, mu):
        """$\\ddot p$ of eq. (19) in this leader's frame (:mod:`formation_jax._models.relative.translation`)."""
        if self.perturbed:
            return relative_acceleration_rotating(p, v, self.r_l, self.omega, self.omega_dot, force_over_mass, mu)
        return relative_acceleration(p, v, self.r_l, self.nu_dot, self.nu_ddot, force_over_mass, mu)


def leader_kinematics(y: FormationState, prm: ModelParams) -> LeaderKinematics:
    """Keplerian orbit rates (or the perturbed leader's osculating frame) and the leader's attitude motion in the
    chosen ``attitude_mode``."""
    if prm.leader:
        return _perturbed_leader_kinematics(y, prm)
    nu = y.nu
    r_l, r_l_dot, nu_dot, nu_ddot, trig = keplerian_rates(prm.p_orbit, prm.e, nu, prm.mu)
    zero3 = jnp.zeros_like(y.w_l)
    e_h = jnp.array([0.0, 0.0, 1.0], dtype=y.w_l.dtype)
    # omega^{lb}_{i,l} = R^{lb}_l nu_dot e_h
    w_il_lb_unit = quat_rotate_inverse(y.q_l, e_h)
    if prm.attitude_mode == "free":
        w_l = y.w_l
        w_l_dot = leader_angular_acceleration_free(w_l, prm.J_l, prm.J_l_inv)  # seed 002 eq. (20), torque-free
        q_l_dot = quat_derivative(y.q_l, w_l - nu_dot * w_il_lb_unit, QUATERNION_STABILIZATION)
        w_state_dot = w_l_dot
    else:  # "lvlh": body fixed in LVLH
        w_l = nu_dot * w_il_lb_unit
        w_l_dot = nu_ddot * w_il_lb_unit
        q_l_dot = jnp.zeros_like(y.q_l)
        w_state_dot = zero3
    return LeaderKinematics(
        r_l=r_l,
        r_l_dot=r_l_dot,
        nu_dot=nu_dot,
        nu_ddot=nu_ddot,
        k_l=eci_z_in_lvlh(prm.inc, prm.argp, nu, trig),
        w_l=w_l,
        w_l_dot=w_l_dot,
        q_l_dot=q_l_dot,
        w_l_state_dot=w_state_dot,
    )


def _perturbed_leader_kinematics(y: FormationState, prm: ModelParams) -> LeaderKinematics:
    """The leader under J2 and drag (conventions.md, "The perturbed leader"): the osculating frame from its ECI
    state, and its attitude: "free" under the gravity-gradient torque when enabled (seed 002 eq. 20 with a
    torque), "lvlh" held in the osculating frame ($\\omega^{lb}_{i,lb} = R^{lb}_l\\omega_l$)."""
    fr = prm.leader_frame(y.r_l, y.v_l)
    w_il_lb = quat_rotate_inverse(y.q_l, fr.omega)  # R^{lb}_l omega_l
    if prm.attitude_mode == "free":
        w_l = y.w_l
        tau = jnp.zeros_like(w_l)
        if prm.gravity_gradient:
            r_lb = quat_rotate_inverse(y.q_l, jnp.stack([fr.r, 0.0 * fr.r, 0.0 * fr.r]))
            tau = gravity_gradient_torque(r_lb, prm.J_l, prm.mu)
        w_l_dot = prm.J_l_inv @ (tau - cross(w_l, prm.J_l @ w_l))
        q_l_dot = quat_derivative(y.q_l, w_l - w_il_lb, QUATERNION_STABILIZATION)
        w_state_dot = w_l_dot
    else:
        w_l = w_il_lb
        w_l_dot = quat_rotate_inverse(y.q_l, fr.omega_dot)
        q_l_dot = jnp.zeros_like(y.q_l)
        w_state_dot = jnp.zeros_like(y.w_l)
    return LeaderKinematics(
        r_l=fr.r, r_l_dot=fr.r_dot, nu_dot=fr.omega[2], nu_ddot=fr.omega_dot[2], k_l=fr.R_i_l[:, 2], w_l=w_l,
        w_l_dot=w_l_dot, q_l_dot=q_l_dot, w_l_state_dot=w_state_dot, omega=fr.omega, omega_dot=fr.omega_dot,
        R_i_l=fr.R_i_l, a_pert=fr.a_pert, accel=fr.accel)


def follower_perturbation_acceleration(p, v, lk: LeaderKinematics, ballistic, prm: ModelParams):
    """$F_d/m_f$ in LVLH components: J2 and drag at the follower (seed 002 Sec. 4, conventions.md), less the
    leader's own when it is perturbed (the perturbations then enter as their difference)."""
    r_f = follower_position(lk.r_l, p)
    # inertial velocity in LVLH components: v_l + v + omega_l x p, v_l = [r_dot, |h|/r, 0] = [r_dot, r nu_dot, 0]
    v_f = jnp.stack([lk.r_l_dot, lk.r_l * lk.nu_dot, 0.0 * lk.r_l]) + v + lk.transport(p)
    a = prm.perturbation(r_f, v_f, lk.k_l, ballistic)
    if lk.perturbed:
        a = a - lk.a_pert
    return a


def _follower_rhs(p, v, q, w, m_f, J_f, J_f_inv, force, torque, ballistic, q_l,
                  lk: LeaderKinematics, prm: ModelParams, extra_force, extra_torque):
    # translation, eq. (19)
    f_over_m = (force + extra_force) / m_f + follower_perturbation_acceleration(
        p, v, lk, ballistic, prm)
    a = lk.relative_acceleration(p, v, f_over_m, prm.mu)
    # rotation, eq. (28)
    wl_fb = quat_rotate_inverse(q, lk.w_l)
    wl_dot_fb = quat_rotate_inverse(q, lk.w_l_dot)
    tau = torque + extra_torque
    if prm.gravity_gradient:
        r_f_l = follower_position(lk.r_l, p)
        r_f_fb = quat_rotate_inverse(q, quat_rotate_inverse(q_l, r_f_l))
        tau = tau + gravity_gradient_torque(r_f_fb, J_f, prm.mu)
    w_dot = relative_angular_acceleration(w, wl_fb, wl_dot_fb, J_f, J_f_inv, tau)
    q_dot = quat_derivative(q, w, QUATERNION_STABILIZATION)
    return v, a, q_dot, w_dot


def formation_vector_field(t, y: FormationState, args) -> FormationState:
    """diffrax-compatible $f(t, y, \\mathrm{args})$ with ``args = (ModelParams, inputs)``.

    ``inputs`` is ``None`` or a callable ``(t, y, leader_kinematics, model_params) -> (force_lvlh (n,3),
    torque_fb (n,3))`` adding follower inputs U (a controller, :mod:`formation_jax._control`).
    """
    prm, inputs = args
    lk = leader_kinematics(y, prm)
    n = y.p.shape[0]
    if inputs is None:
        ef = jnp.zeros((n, 3), y.p.dtype)
        et = jnp.zeros((n, 3), y.p.dtype)
    else:
        ef, et = inputs(t, y, lk, prm)
    return state_derivative(y, prm, lk, ef, et)


def state_derivative(y: FormationState, prm: ModelParams, lk: LeaderKinematics, ef, et) -> FormationState:
    """$\\dot y$ given the leader kinematics ``lk`` of ``y`` and the follower inputs ``ef`` (force, LVLH) and
    ``et`` (torque, body), each (n, 3): the body of :func:`formation_vector_field`, for callers that already
    hold ``lk`` and the inputs (the tracking cost's vector field)."""
    rhs = jax.vmap(_follower_rhs, in_axes=(0,) * 10 + (None, None, None, 0, 0))
    p_dot, v_dot, q_dot, w_dot = rhs(
        y.p, y.v, y.q, y.w, prm.m_f, prm.J_f, prm.J_f_inv, prm.force_lvlh, prm.torque_fb,
        prm.ballistic, y.q_l, lk, prm, ef, et)
    if prm.leader:
        return FormationState(nu=None, q_l=lk.q_l_dot, w_l=lk.w_l_state_dot, p=p_dot, v=v_dot, q=q_dot, w=w_dot,
                              r_l=y.v_l, v_l=lk.accel)
    return FormationState(
        nu=lk.nu_dot, q_l=lk.q_l_dot, w_l=lk.w_l_state_dot, p=p_dot, v=v_dot, q=q_dot, w=w_dot)


def leader_eci_state(sc: Scenario):
    """The leader's ECI position and velocity at t = 0, from its (osculating) elements."""
    o = sc.orbit
    return elements_to_eci(o.semi_major_axis_m, o.eccentricity, o.inclination_rad, o.raan_rad, o.arg_perigee_rad,
                           o.true_anomaly_rad)


def initial_leader_rate(sc: Scenario, prm: ModelParams):
    """$(\\omega_l(0), \\omega^{lb}_{i,lb}(0))$: LVLH's angular velocity (LVLH components; $\\dot\\nu e_h$ for a
    Keplerian leader) and the leader's inertial body rate at t = 0,
    $\\omega^{lb}_{i,lb} = \\omega^{lb}_{l,lb} + R^{lb}_l\\omega_l$ (its scenario rate is relative to LVLH)."""
    o = sc.orbit
    q_l = sc.leader.attitude
    if prm.leader:
        omega = prm.leader_frame(*leader_eci_state(sc)).omega
        return omega, sc.leader.angular_velocity_rad_s + quat_rotate_inverse(q_l, omega)
    nu_dot = true_anomaly_rate(semi_latus_rectum(o.semi_major_axis_m, o.eccentricity), o.eccentricity,
                               o.true_anomaly_rad)
    e_h = jnp.array([0.0, 0.0, 1.0], dtype=q_l.dtype)
    return nu_dot * e_h, sc.leader.angular_velocity_rad_s + nu_dot * quat_rotate_inverse(q_l, e_h)


def initial_state(sc: Scenario, prm: ModelParams) -> FormationState:
    """Initial ODE state from a scenario and its parameters (:func:`formation_jax._models.params.model_params`;
    the leader's rate from :func:`initial_leader_rate`)."""
    _, w_l = initial_leader_rate(sc, prm)
    f = sc.followers
    if prm.leader:
        r_l, v_l = leader_eci_state(sc)
        return FormationState(nu=None, q_l=sc.leader.attitude, w_l=w_l, p=f.position_m, v=f.velocity_m_s,
                              q=f.attitude, w=f.angular_velocity_rad_s, r_l=r_l, v_l=v_l)
    return FormationState(
        nu=sc.orbit.true_anomaly_rad, q_l=sc.leader.attitude, w_l=w_l, p=f.position_m, v=f.velocity_m_s,
        q=f.attitude, w=f.angular_velocity_rad_s)


def unwrap_true_anomaly(nu, nu0):
    """Continuous true anomaly (T,) from wrapped values, on the revolution of ``nu0`` at the first output."""
    nu = jnp.unwrap(nu)
    return nu + 2.0 * jnp.pi * jnp.round((nu0 - nu[0]) / (2.0 * jnp.pi))


def leader_track(sc: Scenario, prm: ModelParams, ys: FormationState):
    """The leader on the output grid of states ``ys`` (leading time axis): its true anomaly (T,), ECI position and
    velocity (T, 3), LVLH's angular velocity (T, 3) and the leader's inertial body rate (T, 3) (the held rate in
    "lvlh" mode)."""
    lks = jax.vmap(lambda y: leader_kinematics(y, prm))(ys)
    w_l = lks.w_l if prm.attitude_mode == "lvlh" else ys.w_l
    omega = jax.vmap(LeaderKinematics.frame_rate)(lks)
    if prm.leader:
        nu = unwrap_true_anomaly(jax.vmap(lambda r, v: true_anomaly_from_eci(r, v, prm.mu))(ys.r_l, ys.v_l),
                                 sc.orbit.true_anomaly_rad)
        return nu, ys.r_l, ys.v_l, omega, w_l
    o = sc.orbit
    r_l, v_l = jax.vmap(lambda nu: elements_to_eci(o.semi_major_axis_m, o.eccentricity, o.inclination_rad,
                                                   o.raan_rad, o.arg_perigee_rad, nu, prm.mu))(ys.nu)
    return ys.nu, r_l, v_l, omega, w_l
