"""Closed forms and invariants: Clohessy-Wiltshire, Kepler, conservation laws, quaternion norm."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj
from formation_jax import orbit as O

MU = 3.986004418e14
RE = 6378137.0


def base(e=0.0, perigee_km=500.0, duration=None, step=None, followers=None, mode="free", leader_w=None,
         j2=False, drag=False):
    a = (RE + perigee_km * 1e3) / (1 - e)
    period = 2 * np.pi * np.sqrt(a**3 / MU)
    return {
        "orbit": {"perigee_altitude_km": perigee_km, "eccentricity": e, "inclination_deg": 30.0,
                  "raan_deg": 10.0, "arg_perigee_deg": 20.0, "true_anomaly_deg": 0.0},
        "leader": {"attitude_mode": mode, "angular_velocity_rad_s": leader_w or [0.0, 0.0, 0.0],
                   "inertia_kg_m2": [[0.05, 0.0, 0.0], [0.0, 0.07, 0.0], [0.0, 0.0, 0.09]]},
        "followers": followers or [{}],
        "perturbations": {"j2": j2, "drag": drag},
        "simulation": {"duration_s": duration or period, "output_step_s": step or period / 20},
    }, a, period


def cw(t, n, p0, v0):
    """Clohessy-Wiltshire solution, x radial, y along-track, z normal."""
    x0, y0, z0 = p0
    vx0, vy0, vz0 = v0
    s, c = np.sin(n * t), np.cos(n * t)
    x = (4 - 3 * c) * x0 + s / n * vx0 + 2 / n * (1 - c) * vy0
    y = 6 * (s - n * t) * x0 + y0 - 2 / n * (1 - c) * vx0 + (4 * s - 3 * n * t) / n * vy0
    z = z0 * c + vz0 * s / n
    return np.stack([x, y, z], axis=-1)


def test_clohessy_wiltshire():
    rho = 100.0
    p0 = [rho / np.sqrt(3)] * 3
    # a bounded CW orbit (vy0 = -2 n x0) and a drifting one
    data, a, period = base(followers=[{"initial": {"position_m": p0}}, {"initial": {"position_m": [0.0, rho, 0.0]}}])
    n = np.sqrt(MU / a**3)
    data["followers"][0]["initial"]["velocity_m_s"] = [0.05, -2 * n * p0[0], 0.02]
    traj = fj.simulate(fj.scenario_from_dict(data))
    t = np.asarray(traj.t)
    bound = 9 * rho**2 / a  # the linearisation error after one orbit
    errs = []
    for k, f in enumerate(data["followers"]):
        init = f["initial"]
        ref = cw(t, n, init["position_m"], init.get("velocity_m_s", [0.0, 0.0, 0.0]))
        errs.append(np.asarray(traj.p)[:, k] - ref)
    err0 = np.linalg.norm(errs[0], axis=-1)
    assert np.max(err0) < bound, (np.max(err0), bound)
    assert np.max(err0) > 1e-2 * bound  # the nonlinear effect is there, at the predicted order
    # A pure along-track offset rho at rest (CW: stays put) sits rho^2/(2a) above the leader's circle with
    # the circular speed of radius a: second order, it falls behind by 6 pi rho^2/a per orbit.
    np.testing.assert_allclose(errs[1][-1, 1], -6 * np.pi * rho**2 / a, rtol=0.05)  # falls behind
    assert np.max(np.abs(errs[1][:, [0, 2]])) < bound


def test_kepler_true_anomaly_and_periodicity():
    e = 0.2
    data, a, period = base(e=e, perigee_km=400.0, duration=None)
    # follower on the leader's orbit, shifted by a time offset dt: its relative state is periodic
    dt = 2.0
    p_orb = a * (1 - e * e)
    nu_f = float(O.true_anomaly_at(dt, a, e, 0.0))
    r_l, v_l = (np.asarray(x) for x in O.elements_to_eci(a, e, np.radians(30), np.radians(10), np.radians(20), 0.0))
    r_f, v_f = (np.asarray(x) for x in O.elements_to_eci(a, e, np.radians(30), np.radians(10), np.radians(20), nu_f))
    R = np.asarray(O.R_i_l(np.radians(10), np.radians(30), np.radians(20), 0.0))
    p0 = R @ (r_f - r_l)
    nud = float(O.true_anomaly_rate(p_orb, e, 0.0))
    v0 = R @ (v_f - v_l) - nud * np.cross([0, 0, 1.0], p0)
    data["followers"] = [{"initial": {"position_m": p0.tolist(), "velocity_m_s": v0.tolist()}}]
    traj = fj.simulate(fj.scenario_from_dict(data))
    t = np.asarray(traj.t)
    # the leader's true anomaly follows Kepler's equation in closed form
    nu_ref = np.asarray([O.true_anomaly_at(ti, a, e, 0.0) for ti in t])
    np.testing.assert_allclose(np.mod(np.asarray(traj.nu) - nu_ref + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-9)
    # periodic relative motion: back to the start after one period
    p = np.asarray(traj.p)[:, 0]
    assert np.linalg.norm(p[-1] - p0) < 1e-4 * np.linalg.norm(p0)
    # and the separation varies along the orbit (it is not trivially constant)
    sep = np.linalg.norm(p, axis=-1)
    assert sep.max() / sep.min() > 1.3


def test_torque_free_bodies_conserve_energy_and_momentum():
    w0 = [0.3, -0.2, 0.4]
    J = [[0.06, 0.001, -0.002], [0.001, 0.08, 0.003], [-0.002, 0.003, 0.035]]
    data, a, period = base(e=0.3, perigee_km=400.0, duration=1200.0, step=60.0, leader_w=[0.05, 0.1, -0.2],
                           followers=[{"inertia_kg_m2": J, "initial": {"angular_velocity_rad_s": w0}}])
    sc = fj.scenario_from_dict(data)
    traj = fj.simulate(sc)
    Q = fj.quaternion
    J = jnp.asarray(J)
    w_f = traj.w[:, 0] + Q.quat_rotate_inverse(traj.q[:, 0], traj.w_l)  # omega^{fb}_{i,fb}
    H = jnp.einsum("ij,tj->ti", J, w_f)
    energy = 0.5 * jnp.sum(w_f * H, axis=-1)
    hnorm = jnp.linalg.norm(H, axis=-1)
    np.testing.assert_allclose(energy / energy[0], 1.0, atol=1e-9)
    np.testing.assert_allclose(hnorm / hnorm[0], 1.0, atol=1e-9)
    # the inertial angular momentum of the follower, expressed in the leader body frame and then mapped
    # back through the (conserved) leader momentum, is fixed: |H_l| too
    Jl = sc.leader.inertia_kg_m2
    Hl = jnp.linalg.norm(traj.w_l @ Jl, axis=-1)
    np.testing.assert_allclose(Hl / Hl[0], 1.0, atol=1e-9)
    # the angle between the two (inertially fixed) momentum vectors is constant
    H_f_lb = Q.quat_rotate(traj.q[:, 0], H)
    H_l = traj.w_l @ Jl.T
    cosang = jnp.sum(H_f_lb * H_l, axis=-1) / (jnp.linalg.norm(H_f_lb, axis=-1) * jnp.linalg.norm(H_l, axis=-1))
    np.testing.assert_allclose(cosang, cosang[0], atol=1e-9)
    # and it really tumbles
    assert float(jnp.max(fj.quaternion.attitude_error_angle(traj.q[0, 0], traj.q[:, 0]))) > 1.0


def test_quaternion_norm_stays_unit_over_a_day_of_tumbling():
    data, a, period = base(e=0.1, perigee_km=600.0, duration=86400.0, step=3600.0, leader_w=[0.02, -0.01, 0.03],
                           followers=[{"inertia_kg_m2": [[0.05, 0, 0], [0, 0.08, 0], [0, 0, 0.06]],
                                       "initial": {"angular_velocity_rad_s": [0.02, 0.03, -0.01]}}])
    data["simulation"].update(rtol=1e-8, atol=1e-8)
    traj = fj.simulate(fj.scenario_from_dict(data))
    # Without the stabilising term of the kinematics the norm drifts to ~5e-7 here (rtol = 1e-8); with it
    # the drift stays at the level of the local tolerance.
    drift = float(jnp.max(jnp.abs(traj.q_norm - 1.0)))
    assert drift < 2e-7, drift
    np.testing.assert_allclose(jnp.linalg.norm(traj.q, axis=-1), 1.0, atol=1e-15)  # outputs are unit
    assert int(traj.stats["num_steps"]) > 1000  # a real day-long solve


def test_seed_scenario_without_perturbations_is_quiet_in_attitude():
    sc = fj.load_scenario()
    sc = dataclasses.replace(sc, perturbations=dataclasses.replace(sc.perturbations, j2=False, drag=False))
    traj = fj.simulate(sc)
    # same attitude, leader free with zero rate relative to LVLH: both spin at nu_dot(0) inertially, q_a fixed
    np.testing.assert_allclose(traj.q[:, 0], np.tile([1.0, 0, 0, 0], (traj.t.shape[0], 1)), atol=1e-12)
    np.testing.assert_allclose(traj.w[:, 0], 0.0, atol=1e-14)


@pytest.mark.parametrize("mode", ["free", "lvlh"])
def test_leader_attitude_modes(mode):
    data, a, period = base(e=0.2, perigee_km=400.0, duration=1200.0, step=100.0, mode=mode)
    traj = fj.simulate(fj.scenario_from_dict(data))
    p = a * (1 - 0.04)
    nud = np.asarray(O.true_anomaly_rate(p, 0.2, traj.nu))
    if mode == "lvlh":
        np.testing.assert_allclose(traj.w_l[:, 2], nud, rtol=1e-12)  # body z along the orbit normal
        np.testing.assert_allclose(traj.q_l, np.tile([1.0, 0, 0, 0], (traj.t.shape[0], 1)), atol=0)
    else:
        # torque-free, symmetric about no axis, started at nu_dot(0) about e_h: keeps spinning at nu_dot(0)
        np.testing.assert_allclose(traj.w_l[:, 2], nud[0], rtol=1e-10)
