"""Flight software in the loop (formation_jax._flight; conventions.md, "Flight software"): the zero-order hold
against the exact discrete Clohessy-Wiltshire recursion, latency, manoeuvres against two joined simulations, the
rocket equation and the propellant, the empty tank, the wheels' angular momentum and speed limit, gradients
through the thrusters against central differences, and the scenario errors."""

import copy
import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import formation_jax as fj
from formation_jax._constants import MU_EARTH
from formation_jax._flight import G0
from formation_jax._math.quaternion import quat_multiply, quat_rotate, quat_rotate_inverse

A_M = 6878.137e3  # circular leader: CW's mean motion sqrt(mu / a^3)


def _axis_thrusters(F=0.05, isp=70.0, min_on=0.0):
    return [{"direction": d, "max_thrust_N": F, "isp_s": isp, "min_on_time_s": min_on}
            for d in ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0])]


def _pd(period, **extra):
    return {"kind": "pd", "position_m": [0.0, 0.0, 0.0], "attitude": [1.0, 0.0, 0.0, 0.0],
            "kp": [0.002, 0.002, 0.002, 1e-3, 1e-3, 1e-3], "kd": [0.05, 0.05, 0.05, 1e-2, 1e-2, 1e-2],
            "period_s": period, **extra}


CW = {  # circular Keplerian leader, no perturbations, a follower ~2 m away under sampled PD
    "orbit": {"semi_major_axis_km": A_M / 1e3, "eccentricity": 0.0},
    "perturbations": {"j2": False, "drag": False},
    "followers": [{"initial": {"position_m": [1.0, -1.5, 0.5], "velocity_m_s": [1e-3, 0.0, -5e-4]}}],
    "control": _pd(10.0),
    "simulation": {"duration_s": 2000.0, "output_step_s": 10.0},
}


def _cw_matrices(n, tau):
    """CW's A, and for a constant input over tau: Phi(tau) and Gamma(tau) = int_0^tau Phi(s) B ds (Van Loan)."""
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3, 0], A[3, 4], A[4, 3], A[5, 2] = 3 * n * n, 2 * n, -2 * n, -n * n
    B = np.vstack([np.zeros((3, 3)), np.eye(3)])
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((3, 9))]]) * tau)
    return A, E[:6, :6], E[:6, 6:]


def _cw_recursion(sc, x0, ticks, latency):
    """The exact discrete CW recursion of the sampled PD (its model compensation is CW's own acceleration in the
    linear regime): x_{k+1} = Phi x_k + Phi(P - L) Gamma(L) u_{k-1} + Gamma(P - L) u_k."""
    n = np.sqrt(MU_EARTH / A_M**3)
    P = float(sc.flight.period_s)
    m = float(sc.followers.mass_kg[0])
    A, Phi, _ = _cw_matrices(n, P)
    _, Phi_rest, G_rest = _cw_matrices(n, P - latency)
    _, _, G_lat = _cw_matrices(n, latency)
    kp, kd = np.asarray(sc.control.kp[:3]), np.asarray(sc.control.kd[:3])
    xs, us, u_prev, x = [x0], [], np.zeros(3), x0
    for _ in range(ticks):
        u = -m * (A[3:] @ x) - kp * x[:3] - kd * x[3:]  # F = comp_t - Kp p - Kd v, comp_t = -m (free accel)
        x = Phi @ x + Phi_rest @ G_lat @ u_prev / m + G_rest @ u / m
        xs.append(x)
        us.append(u)
        u_prev = u
    return np.array(xs), np.array(us)


@pytest.fixture(scope="module")
def cw():
    return fj.scenario_from_dict(copy.deepcopy(CW), "cw.toml")


@pytest.mark.parametrize("latency", [0.0, 3.0])
def test_zero_order_hold_is_the_exact_discrete_cw_recursion(cw, latency):
    sc = eqx.tree_at(lambda s: s.flight.latency_s, cw, jnp.asarray(latency))  # data: the same program
    tr = fj.simulate(sc)
    K = sc.flight.num_ticks
    assert K == 200 and tr.commanded_force_N.shape == (K, 1, 3)
    x = np.concatenate([np.asarray(tr.p[:, 0]), np.asarray(tr.v[:, 0])], axis=-1)  # outputs at the ticks
    xs, us = _cw_recursion(sc, x[0], K, latency)
    for part, scale in ((slice(0, 3), np.max(np.abs(x[:, :3]))), (slice(3, 6), np.max(np.abs(x[:, 3:])))):
        err = np.max(np.abs(x[:, part] - xs[:, part]))
        assert err <= 1e-5 * scale, (latency, part, err / scale)
    # the commands the loop held are the PD law on the states at the ticks (the state decays: compare to scale)
    assert np.max(np.abs(np.asarray(tr.commanded_force_N[:, 0]) - us)) <= 1e-5 * np.max(np.abs(us))
    # the hold is a hold: the closed loop is not the continuous one (a 10 s period moves the state measurably)
    cont = fj.simulate(eqx.tree_at(lambda s: s.flight, sc, None))
    assert np.max(np.abs(np.asarray(cont.p[:, 0]) - x[:, :3])) > 1e-3 * np.max(np.abs(x[:, :3]))


def test_without_flight_keys_nothing_changes():
    sc = fj.scenario_from_dict({k: v for k, v in copy.deepcopy(CW).items() if k != "control"} |
                               {"control": {k: v for k, v in _pd(1.0).items() if k != "period_s"}}, "c.toml")
    assert sc.flight is None
    tr = fj.simulate(sc)
    assert tr.mass_kg is None and tr.commanded_force_N is None


MANEUVER = {  # J2 and drag on the followers, a leader held in LVLH; one LVLH and one body-frame burn at 300 s
    "orbit": {"perigee_altitude_km": 400.0, "eccentricity": 0.01, "inclination_deg": 51.6},
    "leader": {"attitude_mode": "lvlh", "attitude": [0.9, 0.1, 0.3, 0.3]},
    "followers": [
        {"initial": {"position_m": [10.0, -50.0, 5.0], "velocity_m_s": [0.01, 0.0, -0.02]},
         "maneuvers": [{"t_s": 300.0, "dv_m_s": [0.02, -0.01, 0.005]}]},
        {"initial": {"position_m": [-20.0, 30.0, 0.0], "attitude": [0.8, 0.0, 0.6, 0.0],
                     "angular_velocity_rad_s": [0.01, -0.02, 0.005]},
         "maneuvers": [{"t_s": 300.0, "dv_m_s": [0.0, 0.03, -0.01], "frame": "body"}]},
    ],
    "simulation": {"duration_s": 600.0, "output_step_s": 60.0},
}


def test_a_maneuver_equals_two_simulations_joined_with_the_velocity_jumped():
    sc = fj.scenario_from_dict(copy.deepcopy(MANEUVER), "m.toml")
    full = fj.simulate(sc)
    d = copy.deepcopy(MANEUVER)
    for f in d["followers"]:
        del f["maneuvers"]
    d["simulation"]["duration_s"] = 300.0
    first = fj.simulate(fj.scenario_from_dict(d, "a.toml"))
    # the second: from the state at 300 s, the burns added (the body one in LVLH by the attitude there)
    q_l = jnp.asarray(MANEUVER["leader"]["attitude"]) / np.linalg.norm(MANEUVER["leader"]["attitude"])
    q = first.q[-1]
    dv_body = jnp.asarray(MANEUVER["followers"][1]["maneuvers"][0]["dv_m_s"])
    q_l_fb = quat_multiply(q_l, q[1])
    dv = jnp.stack([jnp.asarray(MANEUVER["followers"][0]["maneuvers"][0]["dv_m_s"]), quat_rotate(q_l_fb, dv_body)])
    second = fj.scenario_from_dict(d, "b.toml")
    second = eqx.tree_at(lambda s: (s.orbit.true_anomaly_rad, s.followers.position_m, s.followers.velocity_m_s,
                                    s.followers.attitude, s.followers.angular_velocity_rad_s),
                         second, (first.nu[-1], first.p[-1], first.v[-1] + dv, q, first.w[-1]))
    joined = fj.simulate(second)
    assert np.max(np.abs(np.asarray(full.p[-1] - joined.p[-1]))) <= 1e-6
    assert np.max(np.abs(np.asarray(full.v[-1] - joined.v[-1]))) <= 1e-9
    # the output at the burn's time is the state before it (the left limit), the one after it has the jump
    np.testing.assert_allclose(np.asarray(full.p[5]), np.asarray(first.p[-1]), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(full.v[5]), np.asarray(first.v[-1]), rtol=0, atol=1e-9)
    # no propellant given: the mass is unchanged; the delta-v counts the burns' sizes
    np.testing.assert_array_equal(np.asarray(full.mass_kg), 100.0)
    np.testing.assert_allclose(np.asarray(full.delta_v_m_s[-1]), np.linalg.norm(np.asarray(dv), axis=-1),
                               rtol=1e-14)
    assert np.all(np.asarray(full.delta_v_m_s[:6]) == 0.0)


THRUSTERS = {  # six 50 mN cold-gas thrusters along the body axes, a 1 Hz PD loop, a tank of 0.5 kg, one burn
    "orbit": {"semi_major_axis_km": A_M / 1e3, "eccentricity": 0.001},
    "perturbations": {"j2": False, "drag": False},  # on the follower alone, J2 would push it ~20 m off the target
    "followers": [{"mass_kg": 20.0, "propellant_kg": 0.5,
                   "initial": {"position_m": [5.0, -10.0, 2.0], "attitude": [0.9, 0.3, 0.1, 0.3],
                               "angular_velocity_rad_s": [0.0, 0.001, 0.0]},
                   "thrusters": _axis_thrusters(), "maneuvers": [{"t_s": 50.0, "dv_m_s": [0.0, 0.01, 0.0]}]}],
    # attitude gains for a 1 Hz hold (kd P / J_z = 0.33: the seed's continuous kd = 0.01 is unstable sampled at 1 Hz)
    "control": _pd(1.0, kp=[0.01, 0.01, 0.01, 1e-5, 1e-5, 1e-5], kd=[0.3, 0.3, 0.3, 1e-3, 1e-3, 1e-3]),
    "simulation": {"duration_s": 120.0, "output_step_s": 10.0},
}


@pytest.fixture(scope="module")
def thrusters():
    return fj.scenario_from_dict(copy.deepcopy(THRUSTERS), "thr.toml")


def test_the_rocket_equation_and_the_propellant_of_every_firing(thrusters):
    tr = fj.simulate(thrusters)
    m = np.asarray(tr.mass_kg[:, 0])
    c = 70.0 * G0
    assert np.all(np.diff(m) <= 0.0) and m[0] == 20.0
    # the delta-v of firings and the burn (both at the thrusters' isp) is the rocket equation's
    np.testing.assert_allclose(np.asarray(tr.delta_v_m_s[-1, 0]), c * np.log(m[0] / m[-1]), rtol=1e-8)
    # the mass spent: every pulse's thrust times its on-time over isp g0, and the burn's rocket-equation mass
    on = np.asarray(tr.thrust_on_time_s[:, 0])
    assert np.all(on >= 0.0) and np.all(on <= 1.0) and on.sum() > 10.0  # the loop fired
    m_burn = np.interp(50.0, np.asarray(tr.t), m)  # the output at 50 s: before the burn
    burn = m_burn * (1.0 - np.exp(-0.01 / c))
    assert abs((m[0] - m[-1]) - (0.05 * on.sum() / c + burn)) <= 1e-9 * m[0]
    # the firings pushed the follower towards the target, by the thrust and not by an ideal force
    assert np.linalg.norm(np.asarray(tr.p[-1, 0])) < 0.5 * np.linalg.norm(THRUSTERS["followers"][0]["initial"]
                                                                          ["position_m"])


def test_an_empty_tank_gives_no_thrust(thrusters):
    sc = eqx.tree_at(lambda s: s.flight.hardware.propellant_kg, thrusters, jnp.asarray([0.004]))  # data
    tr = fj.simulate(sc)
    m = np.asarray(tr.mass_kg[:, 0])
    assert np.all(np.diff(m) <= 0.0)
    assert abs(m[-1] - (20.0 - 0.004)) <= 1e-12 * 20.0  # spent to the last gram, never beyond
    on = np.asarray(tr.thrust_on_time_s[:, 0])
    last = np.max(np.nonzero(on.sum(axis=-1))[0])
    assert last < 110 and np.all(on[last + 1:] == 0.0)  # nothing fired once the tank was empty
    np.testing.assert_allclose(np.asarray(tr.delta_v_m_s[-1, 0]), 70.0 * G0 * np.log(m[0] / m[-1]), rtol=1e-8)


def test_gradient_through_the_thrusters_matches_central_differences(thrusters):
    sc = eqx.tree_at(lambda s: s.simulation.duration_s, thrusters, jnp.asarray(30.0))

    def cost(kd, adjoint=None):
        tr = fj.simulate(eqx.tree_at(lambda s: s.control.kd, sc, kd), adjoint=adjoint)
        return jnp.sum(tr.p[-1] ** 2) + 100.0 * jnp.sum(tr.v[-1] ** 2)

    kd = sc.control.kd
    # fj.DiscreteAdjoint(): with the loop, diffrax's RecursiveCheckpointAdjoint (simulate's default) in its place
    g = np.asarray(jax.grad(lambda k: cost(k, fj.DiscreteAdjoint()))(kd))
    # forward mode (diffrax.ForwardMode) through the same loop: the same derivative
    _, jvp = jax.jvp(lambda k: cost(k, diffrax.ForwardMode()), (kd,), (jnp.zeros(6).at[0].set(1.0),))
    assert float(jvp) == pytest.approx(g[0], rel=1e-8)
    h = 1e-4
    for i in (0, 1, 2, 5):  # the attitude gains too: the body turns the thrust during a pulse, and saturation
        e = jnp.zeros(6).at[i].set(h * kd[i] / kd[0])  # is per thruster, in the body axes
        fd = (cost(kd + e) - cost(kd - e)) / (2 * e[i])
        assert abs(g[i] - fd) <= 1e-5 * abs(fd) + 1e-10, (i, g[i], fd)


WHEELS = {  # three wheels take the attitude loop's torque at 1 Hz; no external torque (no gravity gradient)
    "orbit": {"semi_major_axis_km": A_M / 1e3, "eccentricity": 0.0},
    "perturbations": {"j2": False, "drag": False},
    "followers": [
        {"initial": {"position_m": [2.0, -3.0, 1.0], "attitude": [0.8, 0.0, 0.6, 0.0],
                     "angular_velocity_rad_s": [0.01, -0.02, 0.015]},
         "wheels": [{"axis": a, "inertia_kg_m2": 2e-3, "max_torque_Nm": 5e-3, "max_speed_rad_s": 600.0,
                     "speed_rad_s": 10.0} for a in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])]},
        {"initial": {"position_m": [-2.0, 3.0, 0.0], "attitude": [0.6, 0.8, 0.0, 0.0]},
         "wheels": [{"axis": a, "inertia_kg_m2": 2e-3, "max_torque_Nm": 5e-3, "max_speed_rad_s": 0.3}
                    for a in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])]},
    ],
    "control": _pd(1.0, kp=[1e-3] * 3 + [1e-4] * 3, kd=[0.05] * 3 + [2e-3] * 3),
    "simulation": {"duration_s": 200.0, "output_step_s": 5.0},
}


def test_wheels_conserve_angular_momentum_and_stop_at_their_speed_limit():
    sc = fj.scenario_from_dict(copy.deepcopy(WHEELS), "w.toml")
    tr = fj.simulate(sc)
    J = np.asarray(sc.followers.inertia_kg_m2)
    _, q_i_fb = tr.eci_attitudes()
    w_abs = np.asarray(tr.w) + np.asarray(jax.vmap(jax.vmap(quat_rotate_inverse, (0, None)))(tr.q, tr.w_l))
    speeds = np.asarray(tr.wheel_speed_rad_s)  # (T, n, 3): about the body axes
    H_fb = np.einsum("nij,tnj->tni", J, w_abs) + 2e-3 * speeds
    H_i = np.asarray(jax.vmap(jax.vmap(quat_rotate))(jnp.asarray(q_i_fb), jnp.asarray(H_fb)))
    for k in range(2):
        scale = np.linalg.norm(H_i[0, k])
        assert np.max(np.abs(H_i[:, k] - H_i[0, k])) <= 1e-10 * scale, (k, np.max(np.abs(H_i[:, k] - H_i[0, k])))
    # the first follower's wheels absorbed its spin (the attitude settled), the second's ran into their limit
    assert np.max(np.abs(speeds[:, 0] - 10.0)) > 1.0
    top = np.max(np.abs(speeds[:, 1]), axis=0)
    assert np.all(top <= 0.3 * (1 + 1e-12)) and np.any(top >= 0.3 * (1 - 1e-12))
    assert tr.mass_kg.shape == (tr.t.shape[0], 2) and tr.thrust_on_time_s.shape == (200, 2, 0)


@pytest.mark.parametrize("change,key,match", [
    (lambda d: d["control"].pop("period_s") and None, "followers[0].thrusters", "give control.period_s"),
    (lambda d: d["control"].update(latency_s=1.0), "control.latency_s", "must be < control.period_s"),
    (lambda d: d["control"].update(modulator="pwm"), "control.modulator", "unknown modulator"),
    (lambda d: d["control"].update(level_on=0.2), "control.level_off", "0 <= level_off <= level_on"),
    (lambda d: d["control"].update(kind="none"), "control.period_s", "needs a controller"),
    (lambda d: d["followers"][0]["thrusters"][0].update(direction=[1.0, 1.0, 0.0]),
     "followers[0].thrusters[0].direction", "direction is not unit"),
    (lambda d: d["followers"][0]["thrusters"][0].pop("max_thrust_N"), "followers[0].thrusters[0].max_thrust_N",
     "missing"),
    (lambda d: d["followers"][0]["thrusters"][0].pop("isp_s"), "followers[0].thrusters[0].isp_s",
     "propellant_kg is given"),
    (lambda d: d["followers"][0].update(propellant_kg=20.0), "followers[0].propellant_kg", "must be <"),
    (lambda d: d["followers"][0]["maneuvers"][0].update(t_s=500.0), "followers[0].maneuvers[0].t_s",
     "after the end"),
    (lambda d: d["followers"][0]["maneuvers"][0].update(frame="eci"), "followers[0].maneuvers[0].frame",
     "unknown frame"),
    (lambda d: d["followers"][0].update(wheels=[{"axis": [0, 0, 1.0], "inertia_kg_m2": 1e-3, "max_torque_Nm": 1e-3,
                                                 "max_speed_rad_s": 10.0, "speed_rad_s": 11.0}]),
     "followers[0].wheels[0].speed_rad_s", "<= max_speed_rad_s"),
])
def test_bad_flight_software_keys_are_errors_naming_the_key(change, key, match):
    d = copy.deepcopy(THRUSTERS)
    change(d)
    with pytest.raises(fj.ScenarioError, match=match) as info:
        fj.scenario_from_dict(d, "bad.toml")
    assert key in str(info.value) and "bad.toml" in str(info.value)


def test_latency_without_a_period_is_an_error():
    d = copy.deepcopy(CW)
    d["control"] = {k: v for k, v in _pd(1.0).items() if k != "period_s"} | {"latency_s": 0.1}
    with pytest.raises(fj.ScenarioError, match="control.latency_s: only used with control.period_s"):
        fj.scenario_from_dict(d, "bad.toml")


def test_tune_lowers_the_cost_through_schmitt_pulses_and_wheels():
    d = copy.deepcopy(THRUSTERS)
    f = d["followers"][0]
    f["thrusters"] = _axis_thrusters(min_on=0.05)
    f["wheels"] = [{"axis": a, "inertia_kg_m2": 2e-3, "max_torque_Nm": 5e-3, "max_speed_rad_s": 600.0}
                   for a in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])]
    d["control"].update(modulator="schmitt", kp=[1e-3] * 3 + [1e-5] * 3, kd=[0.1] * 3 + [1e-3] * 3)
    d["tuning"] = {"steps": 4, "learning_rate": 0.2, "horizon_s": 60.0, "weight_attitude": 10.0,
                   "weight_control": 1.0}
    sc = fj.scenario_from_dict(d, "tune.toml")
    tuned, history = fj.tune(sc, progress=False)
    # every step downhill, through the deadband's straight-through surrogate (the notebook halves it at full size)
    assert np.all(np.diff(history) < 0.0) and history[-1] < 0.95 * history[0], history
    assert float(fj.tracking_cost(tuned)) == pytest.approx(history[-1], rel=1e-12)


CW_TOML = """
[orbit]
semi_major_axis_km = 6878.137
eccentricity = 0.0
[perturbations]
j2 = false
drag = false
[[followers]]
initial.position_m = [1.0, -1.5, 0.5]
initial.velocity_m_s = [1e-3, 0.0, -5e-4]
[control]
kind = "pd"
position_m = [0.0, 0.0, 0.0]
attitude = [1.0, 0.0, 0.0, 0.0]
kp = [0.002, 0.002, 0.002, 1e-3, 1e-3, 1e-3]
kd = [0.05, 0.05, 0.05, 1e-2, 1e-2, 1e-2]
period_s = 10.0
[simulation]
duration_s = 2000.0
output_step_s = 10.0
"""


def test_the_command_writes_the_ticks_and_refuses_them_without_a_period(tmp_path, cw, capsys):
    from formation_jax._cli.main import main

    scen = tmp_path / "cw.toml"
    scen.write_text(CW_TOML)
    rc = main(["simulate", str(scen), "--out", str(tmp_path / "t.csv"), "--actuators", str(tmp_path / "a.csv"),
               "--no-plots", "--no-progress", "--no-cache"])
    assert rc == 0
    header = (tmp_path / "a.csv").read_text().splitlines()[0]
    assert header == "follower,tick,t_s,Fx_N,Fy_N,Fz_N,mass_kg"  # no thrusters, no wheels: no such columns
    rows = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    tr = fj.simulate(cw)
    assert rows.shape == (200, 7)
    np.testing.assert_array_equal(rows[:, 2], np.asarray(tr.tick_t_s))
    np.testing.assert_allclose(rows[:, 3:6], np.asarray(tr.commanded_force_N[:, 0]), rtol=1e-9, atol=1e-15)
    assert np.all(rows[:, 6] == 100.0)
    scen.write_text(CW_TOML.replace("period_s = 10.0", ""))
    assert main(["simulate", str(scen), "--actuators", str(tmp_path / "b.csv"), "--no-plots"]) == 2
    assert "--actuators" in capsys.readouterr().err and not (tmp_path / "b.csv").exists()


@pytest.mark.parametrize("model,form", [("relative-eci", 1), ("absolute", 1), ("absolute", 4)])
def test_every_model_flies_the_same_loop(thrusters, model, form):
    """Seed 002's ECI form and seed 000's absolute formation (forms 1 and 4: inertial and body derivatives) with the
    same thrusters, tank and burn: the trajectory, mass and firings of the relative model, to the integration
    tolerance."""
    rel = fj.simulate(thrusters)
    eci = fj.simulate(eqx.tree_at(lambda s: s.simulation, thrusters,
                                  dataclasses.replace(thrusters.simulation, model=model, form=form)))
    assert np.max(np.abs(np.asarray(rel.p - eci.p))) <= 1e-6
    assert np.max(np.abs(np.asarray(rel.v - eci.v))) <= 1e-8
    np.testing.assert_allclose(np.asarray(eci.mass_kg), np.asarray(rel.mass_kg), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(eci.thrust_on_time_s), np.asarray(rel.thrust_on_time_s), rtol=0,
                               atol=1e-6)


def test_the_flight_software_commands_the_nominal_thrusters_and_the_actual_ones_fire(thrusters):
    """A thrust error unknown to the software (what Monte Carlo's thrust_fraction draws): the first tick's on-times
    are the nominal run's, the mass flow and the motion are those of the weaker thrusters."""
    nominal = fj.simulate(thrusters)
    hw = thrusters.flight.hardware
    weak = fj.simulate(eqx.tree_at(lambda s: s.flight.hardware.max_thrust_N, thrusters, 0.8 * hw.max_thrust_N))
    np.testing.assert_array_equal(np.asarray(weak.thrust_on_time_s[0]), np.asarray(nominal.thrust_on_time_s[0]))
    spent = lambda tr: float(tr.tick_mass_kg[0, 0] - tr.tick_mass_kg[1, 0])  # noqa: E731
    assert spent(weak) == pytest.approx(0.8 * spent(nominal), rel=1e-12)
    assert np.max(np.abs(np.asarray(weak.p[-1] - nominal.p[-1]))) > 1e-3
