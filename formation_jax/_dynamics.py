r"""The formation vector field $f(t, y, \mathrm{args})$: one leader and all its followers in one ODE.

State :class:`FormationState`: the leader's true anomaly $\nu$, its attitude $q_{l,lb}$ and body rate
$\omega^{lb}_{i,lb}$ (integrated when ``attitude_mode = "free"``, held when ``"lvlh"``), and for each
follower (leading follower axis) the relative state of seed 002 eqs. (30)-(31): $p$, $\dot p$ (LVLH),
$q_a = q_{lb,fb}$ and $\omega = \omega^{fb}_{lb,fb}$.

The right-hand side is written with products only (no matrices built, no linear solves: $J^{-1}$ is
precomputed in :class:`ModelParams`); it equals the seed's matrix form
(:func:`formation_jax._model.model_6dof`), which the tests check.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._constants import MU_EARTH
from ._orbit import (
    eci_z_in_lvlh,
    frame_transport,
    orbit_radius,
    radius_rate,
    semi_latus_rectum,
    true_anomaly_accel,
    true_anomaly_rate,
)
from ._perturbations.atmosphere import ATMOSPHERES
from ._perturbations.drag import drag_acceleration
from ._perturbations.gravity_gradient import gravity_gradient_torque
from ._perturbations.j2 import j2_acceleration
from ._quaternion import quat_derivative, quat_rotate_inverse
from ._rotation import leader_angular_acceleration_free, relative_angular_acceleration
from ._scenario import Scenario
from ._translation import follower_position, relative_acceleration

QUATERNION_STABILIZATION = 0.01
r"""Gain k [1/s] of the norm-stabilising term $\tfrac{k}{2}(1 - |q|^2) q$ added to every quaternion
kinematics (zero on the unit sphere)."""


class FormationState(eqx.Module):
    """ODE state. Leader: ``nu`` (), ``q_l`` $q_{l,lb}$ (4), ``w_l`` $\\omega^{lb}_{i,lb}$ (3).
    Followers (n, .): ``p``, ``v`` (LVLH), ``q`` $q_{lb,fb}$, ``w`` $\\omega^{fb}_{lb,fb}$."""

    nu: Float[Array, ""]
    q_l: Float[Array, "4"]
    w_l: Float[Array, "3"]
    p: Float[Array, "n 3"]
    v: Float[Array, "n 3"]
    q: Float[Array, "n 4"]
    w: Float[Array, "n 3"]


class ModelParams(eqx.Module):
    """Everything the vector field needs, derived once from a :class:`Scenario` (differentiably)."""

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
    attitude_mode: str = eqx.field(static=True)
    j2: bool = eqx.field(static=True)
    drag: bool = eqx.field(static=True)
    atmosphere: str = eqx.field(static=True)
    gravity_gradient: bool = eqx.field(static=True)
    mu: float = eqx.field(static=True, default=MU_EARTH)

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "ModelParams":
        o, f, pt = sc.orbit, sc.followers, sc.perturbations
        return cls(
            p_orbit=semi_latus_rectum(o.semi_major_axis_m, o.eccentricity),
            e=o.eccentricity,
            inc=o.inclination_rad,
            argp=o.arg_perigee_rad,
            J_l=sc.leader.inertia_kg_m2,
            J_l_inv=jnp.linalg.inv(sc.leader.inertia_kg_m2),
            m_f=f.mass_kg,
            J_f=f.inertia_kg_m2,
            J_f_inv=jnp.linalg.inv(f.inertia_kg_m2),
            force_lvlh=f.constant_force_lvlh_N,
            torque_fb=f.constant_torque_body_Nm,
            ballistic=pt.drag_coefficient * f.drag_area_m2 / f.mass_kg,
            attitude_mode=sc.leader.attitude_mode,
            j2=pt.j2,
            drag=pt.drag,
            atmosphere=pt.atmosphere,
            gravity_gradient=pt.gravity_gradient,
        )


class LeaderKinematics(eqx.Module):
    """Leader orbit and attitude quantities at one instant."""

    r_l: Float[Array, ""]
    r_l_dot: Float[Array, ""]
    nu_dot: Float[Array, ""]
    nu_ddot: Float[Array, ""]
    k_l: Float[Array, "3"]  # ECI z axis in LVLH components
    w_l: Float[Array, "3"]  # omega^{lb}_{i,lb}
    w_l_dot: Float[Array, "3"]  # its rate
    q_l_dot: Float[Array, "4"]
    w_l_state_dot: Float[Array, "3"]


def leader_kinematics(y: FormationState, prm: ModelParams) -> LeaderKinematics:
    """Keplerian orbit rates and the leader's attitude motion in the chosen ``attitude_mode``."""
    nu = y.nu
    r_l = orbit_radius(prm.p_orbit, prm.e, nu)
    nu_dot = true_anomaly_rate(prm.p_orbit, prm.e, nu, prm.mu)
    nu_ddot = true_anomaly_accel(prm.p_orbit, prm.e, nu, prm.mu)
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
        r_l_dot=radius_rate(prm.p_orbit, prm.e, nu, prm.mu),
        nu_dot=nu_dot,
        nu_ddot=nu_ddot,
        k_l=eci_z_in_lvlh(prm.inc, prm.argp, nu),
        w_l=w_l,
        w_l_dot=w_l_dot,
        q_l_dot=q_l_dot,
        w_l_state_dot=w_state_dot,
    )


def follower_perturbation_acceleration(p, v, lk: LeaderKinematics, ballistic, prm: ModelParams):
    """$F_d/m_f$ in LVLH components: J2 and drag at the follower (seed 002 Sec. 4, conventions.md)."""
    r_f = follower_position(lk.r_l, p)
    a = jnp.zeros_like(p)
    if prm.j2:
        a = a + j2_acceleration(r_f, lk.k_l, prm.mu)
    if prm.drag:
        # inertial velocity in LVLH components: v_l + v + nu_dot e_h x p
        v_f = jnp.stack([lk.r_l_dot, lk.r_l * lk.nu_dot, 0.0 * lk.r_l]) + v + frame_transport(lk.nu_dot, p)
        a = a + drag_acceleration(r_f, v_f, lk.k_l, ballistic, ATMOSPHERES[prm.atmosphere])
    return a


def _follower_rhs(p, v, q, w, m_f, J_f, J_f_inv, force, torque, ballistic, q_l,
                  lk: LeaderKinematics, prm: ModelParams, extra_force, extra_torque):
    # translation, eq. (19)
    f_over_m = (force + extra_force) / m_f + follower_perturbation_acceleration(
        p, v, lk, ballistic, prm)
    a = relative_acceleration(p, v, lk.r_l, lk.nu_dot, lk.nu_ddot, f_over_m, prm.mu)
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
    return FormationState(
        nu=lk.nu_dot, q_l=lk.q_l_dot, w_l=lk.w_l_state_dot, p=p_dot, v=v_dot, q=q_dot, w=w_dot)


def initial_leader_rate(sc: Scenario):
    """$(\\dot\\nu(0), \\omega^{lb}_{i,lb}(0))$: the leader's true-anomaly rate and inertial body rate at t = 0,
    $\\omega^{lb}_{i,lb} = \\omega^{lb}_{l,lb} + R^{lb}_l\\dot\\nu e_h$ (its scenario rate is relative to LVLH)."""
    o = sc.orbit
    nu_dot = true_anomaly_rate(semi_latus_rectum(o.semi_major_axis_m, o.eccentricity), o.eccentricity,
                               o.true_anomaly_rad)
    q_l = sc.leader.attitude
    e_h = jnp.array([0.0, 0.0, 1.0], dtype=q_l.dtype)
    return nu_dot, sc.leader.angular_velocity_rad_s + nu_dot * quat_rotate_inverse(q_l, e_h)


def initial_state(sc: Scenario) -> FormationState:
    """Initial ODE state from a scenario (the leader's rate from :func:`initial_leader_rate`)."""
    _, w_l = initial_leader_rate(sc)
    f = sc.followers
    return FormationState(
        nu=sc.orbit.true_anomaly_rad, q_l=sc.leader.attitude, w_l=w_l, p=f.position_m, v=f.velocity_m_s,
        q=f.attitude, w=f.angular_velocity_rad_s)
