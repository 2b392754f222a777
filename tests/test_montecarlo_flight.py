"""Monte Carlo with flight software: independent stepping (shared stepping refuses it), the propellant and delta-v
of every sample, the thrust magnitude and direction and the manoeuvre magnitude and pointing dispersions (drawn,
recorded, re-run), the npz and checkpoint keys, the summary, and a scenario without flight software unchanged.

One flight scenario (one follower, six thrusters at 1 Hz, a tank, one manoeuvre, 40 s) and one chunk size, so its
campaign compiles once for the module (the dispersion values are array leaves: a zero-sigma campaign is the same
program); one campaign without flight software, of the shapes it had before.
"""

from __future__ import annotations

import copy

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj
from formation_jax._campaigns.dispersion import draw_inputs, sample_key, with_inputs
from formation_jax._campaigns.montecarlo import host_bytes_per_sample, resolve_stepping

CHUNK = 4
ROUNDING = {"rtol": 1e-10, "atol": 1e-12}
"""A sample re-run alone by ``simulate`` (another compiled program): rounding, far below rtol = 1e-8."""
SIGMA = {"thrust_fraction": 0.05, "thrust_direction_rad": 0.02, "maneuver_fraction": 0.1,
         "maneuver_pointing_rad": 0.05}
AXES = ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0])


def _thrusters(directions=AXES):
    return [{"direction": list(d), "max_thrust_N": 0.05, "isp_s": 70.0} for d in directions]


FLIGHT = {  # a follower 11 m off its target under a 1 Hz PD loop through six 50 mN thrusters, one burn at 20 s
    "orbit": {"semi_major_axis_km": 6878.137, "eccentricity": 0.001},
    "perturbations": {"j2": False, "drag": False},
    "followers": [{"mass_kg": 20.0, "propellant_kg": 0.5,
                   "initial": {"position_m": [5.0, -10.0, 2.0], "attitude": [0.9, 0.3, 0.1, 0.3],
                               "angular_velocity_rad_s": [0.0, 0.001, 0.0]},
                   "thrusters": _thrusters(), "maneuvers": [{"t_s": 20.0, "dv_m_s": [0.0, 0.01, 0.002]}]}],
    "control": {"kind": "pd", "position_m": [0.0, 0.0, 0.0], "attitude": [1.0, 0.0, 0.0, 0.0], "period_s": 1.0,
                "kp": [0.01, 0.01, 0.01, 1e-5, 1e-5, 1e-5], "kd": [0.3, 0.3, 0.3, 1e-3, 1e-3, 1e-3]},
    "simulation": {"duration_s": 40.0, "output_step_s": 10.0, "rtol": 1e-8, "atol": 1e-8},
    "montecarlo": {"samples": CHUNK, "seed": 5, "dispersion": {"position_m": [0.5, 0.5, 0.5], **SIGMA}},
}
PLAIN = {  # without flight software: the keys and shapes of every campaign before it
    "followers": [{"initial": {"position_m": [0.0, 10.0, 0.0]}}],
    "simulation": {"duration_s": 60.0, "output_step_s": 20.0, "rtol": 1e-8, "atol": 1e-8},
    "montecarlo": {"samples": 3, "seed": 2, "dispersion": {"position_m": [1.0, 1.0, 1.0], "mass_fraction": 0.01}},
}
PLAIN_KEYS = [  # MonteCarloResult.arrays() (the npz entries, in order) before flight software
    "t", "nominal_position_m", "initial_position_m", "initial_velocity_m_s", "initial_attitude",
    "initial_angular_velocity_rad_s", "drag_coefficient", "mass_kg", "inertia_kg_m2", "leader_drag_area_m2",
    "final_position_m", "final_velocity_m_s", "final_attitude", "final_angular_velocity_rad_s", "min_separation_m",
    "status", "num_steps", "position_error_mean_m", "position_error_std_m", "position_error_p5_m",
    "position_error_p50_m", "position_error_p95_m", "seed", "keep_out_radius_m", "stepping", "group"]
PER_SAMPLE = PLAIN_KEYS[2:17]
FLIGHT_KEYS = ["max_thrust_N", "thruster_direction", "maneuver_dv_m_s", "propellant_kg", "delta_v_m_s"]
OLD_INPUTS = ("position_m", "velocity_m_s", "attitude", "angular_velocity_rad_s", "drag_coefficient", "mass_kg",
              "inertia_kg_m2", "leader_drag_area_m2")


def scenario(data=FLIGHT, source="flight.toml", **changes):
    d = copy.deepcopy(data)
    d["montecarlo"]["dispersion"].update(changes)
    return fj.scenario_from_dict(d, source)


@eqx.filter_jit
def draws(sc, dispersion, seed, ks):
    """Samples ``ks`` of ``seed`` (jitted: op by op, a draw takes seconds)."""
    return jax.vmap(lambda k: draw_inputs(sc, dispersion, sample_key(seed, k)))(ks)


def zero(dispersion):
    return jax.tree.map(jnp.zeros_like, dispersion)


@pytest.fixture(scope="module")
def sc():
    return scenario()


@pytest.fixture(scope="module")
def mc(sc):
    return fj.monte_carlo(sc, chunk=CHUNK, progress=False)


def test_shared_stepping_refuses_flight_software_and_auto_is_independent(sc, mc):
    assert resolve_stepping(sc) == "independent"
    with pytest.raises(ValueError, match=r'thruster pulses .* need stepping="independent"'):
        fj.monte_carlo(sc, stepping="shared", chunk=CHUNK, progress=False)
    with pytest.raises(ValueError, match="thruster pulses"):
        fj.monte_carlo(sc, group=4, chunk=CHUNK, progress=False)
    assert (mc.stepping, mc.group) == ("independent", 0)
    assert mc.failures == 0


def test_propellant_and_delta_v_are_those_of_the_sample_re_run(sc, mc):
    S, n = CHUNK, 1
    assert mc.propellant_kg.shape == mc.delta_v_m_s.shape == (S, n)
    assert np.all(mc.propellant_kg > 1e-4) and np.all(mc.delta_v_m_s > 0.01)  # the loop fired, the burn too
    assert len(np.unique(mc.propellant_kg)) == S  # each sample its own hardware and state
    for k in (0, 3):
        member = mc.member_scenario(sc, k)
        hw = member.flight.hardware  # the recorded hardware is what the sample ran with
        np.testing.assert_array_equal(hw.max_thrust_N, mc.max_thrust_N[k])
        np.testing.assert_array_equal(hw.thruster_direction, mc.thruster_direction[k])
        np.testing.assert_array_equal(hw.maneuver_dv_m_s, mc.maneuver_dv_m_s[k])
        tr = fj.simulate(member)
        m = np.asarray(tr.mass_kg[:, 0])
        assert m[0] == mc.mass_kg[k, 0]
        np.testing.assert_allclose(mc.propellant_kg[k], np.asarray(tr.mass_kg[0] - tr.mass_kg[-1]), rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(mc.delta_v_m_s[k], np.asarray(tr.delta_v_m_s[-1]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(mc.final_position_m[k], np.asarray(tr.p[-1]), **ROUNDING)
        # one isp for the thrusters and the burn: the delta-v is the rocket equation's
        np.testing.assert_allclose(mc.delta_v_m_s[k, 0], 70.0 * 9.80665 * np.log(m[0] / m[-1]), rtol=1e-8)


def test_dispersed_hardware_is_recorded(sc, mc):
    hw = sc.flight.hardware
    F, d, dv = np.asarray(hw.max_thrust_N), np.asarray(hw.thruster_direction), np.asarray(hw.maneuver_dv_m_s)
    assert mc.max_thrust_N.shape == (CHUNK, 1, 6) and mc.thruster_direction.shape == (CHUNK, 1, 6, 3)
    assert mc.maneuver_dv_m_s.shape == (CHUNK, 1, 1, 3)
    scale = mc.max_thrust_N / F
    assert np.all(scale != 1.0) and np.all(np.abs(scale - 1.0) < 5 * SIGMA["thrust_fraction"])
    np.testing.assert_allclose(np.linalg.norm(mc.thruster_direction, axis=-1), 1.0, rtol=0, atol=1e-15)
    tilt = np.arccos(np.clip(np.sum(mc.thruster_direction * d, axis=-1), -1.0, 1.0))
    assert np.all(tilt > 0.0) and np.all(tilt < 5 * SIGMA["thrust_direction_rad"])
    ratio = np.linalg.norm(mc.maneuver_dv_m_s, axis=-1) / np.linalg.norm(dv, axis=-1)
    assert np.all(ratio != 1.0) and np.all(np.abs(ratio - 1.0) < 5 * SIGMA["maneuver_fraction"])
    # the npz records what sample k drew from its key
    drawn = draws(sc, sc.montecarlo.dispersion, 5, jnp.arange(CHUNK))
    for name in ("max_thrust_N", "thruster_direction", "maneuver_dv_m_s", "position_m"):
        field = "initial_position_m" if name == "position_m" else name
        np.testing.assert_allclose(getattr(mc, field), getattr(drawn, name), rtol=1e-14, atol=1e-16)


def test_draws_follow_the_documented_laws_and_leave_the_other_draws_unchanged():
    # two followers, the second with two thrusters and no manoeuvre: its padding stays zero
    data = copy.deepcopy(FLIGHT)
    data["followers"].append({"mass_kg": 10.0, "initial": {"position_m": [0.0, 5.0, 0.0]},
                              "thrusters": _thrusters([[0.6, 0.8, 0.0], [0.0, -0.6, -0.8]])})
    data["montecarlo"]["dispersion"].update(attitude_rad=0.01, mass_fraction=0.02, inertia_fraction=0.01)
    sc2 = fj.scenario_from_dict(data, "two.toml")
    disp = sc2.montecarlo.dispersion
    ks = jnp.arange(4000)
    x = draws(sc2, disp, 11, ks)
    hw = sc2.flight.hardware
    F = np.asarray(hw.max_thrust_N)
    scale = np.asarray(x.max_thrust_N)[:, 0] / F[0]  # (S, 6)
    assert abs(scale.mean() - 1.0) < 0.005 and abs(scale.std() / SIGMA["thrust_fraction"] - 1.0) < 0.05
    d0 = np.asarray(hw.thruster_direction)
    d = np.asarray(x.thruster_direction)
    np.testing.assert_allclose(np.linalg.norm(d[:, :, :2], axis=-1), 1.0, rtol=0, atol=1e-15)
    # the tilt of the +x thruster: y and z components, each of 1-sigma sigma; the angle Rayleigh, no x rotation
    sig = SIGMA["thrust_direction_rad"]
    perp = np.arcsin(d[:, 0, 0, 1:])
    assert np.all(np.abs(perp.std(axis=0) / sig - 1.0) < 0.05)
    angle = np.arccos(np.clip(np.sum(d * d0, axis=-1)[:, :, :2], -1.0, 1.0))
    assert abs(angle.mean() / (sig * np.sqrt(np.pi / 2)) - 1.0) < 0.03
    # padding: follower 1's thrusters 2..5 and every manoeuvre slot past the count stay zero
    assert np.all(d[:, 1, 2:] == 0.0) and np.all(np.asarray(x.max_thrust_N)[:, 1, 2:] == 0.0)
    assert np.all(np.asarray(x.maneuver_dv_m_s)[:, 1] == 0.0)
    dv0 = np.asarray(hw.maneuver_dv_m_s)[0, 0]
    dv = np.asarray(x.maneuver_dv_m_s)[:, 0, 0]
    ratio = np.linalg.norm(dv, axis=-1) / np.linalg.norm(dv0)
    assert abs(ratio.mean() - 1.0) < 0.01 and abs(ratio.std() / SIGMA["maneuver_fraction"] - 1.0) < 0.05
    cos = np.sum(dv * dv0, axis=-1) / (np.linalg.norm(dv, axis=-1) * np.linalg.norm(dv0))
    pointing = np.arccos(np.clip(cos, -1.0, 1.0))
    assert abs(pointing.mean() / (SIGMA["maneuver_pointing_rad"] * np.sqrt(np.pi / 2)) - 1.0) < 0.03
    # the draws of every other dispersion are those of the same scenario without flight software (own fold_in)
    plain = copy.deepcopy(data)
    for f in plain["followers"]:
        f.pop("thrusters", None), f.pop("maneuvers", None), f.pop("propellant_kg", None)
    plain["control"].pop("period_s")
    plain["montecarlo"]["dispersion"] = {k: v for k, v in plain["montecarlo"]["dispersion"].items() if k not in SIGMA}
    sc_plain = fj.scenario_from_dict(plain, "plain.toml")
    assert sc_plain.flight is None
    y = draws(sc_plain, sc_plain.montecarlo.dispersion, 11, ks)
    assert y.max_thrust_N is None and y.thruster_direction is None and y.maneuver_dv_m_s is None
    for name in OLD_INPUTS:
        np.testing.assert_array_equal(getattr(x, name), getattr(y, name), err_msg=name)


def test_zero_sigma_gives_the_nominal_hardware_exactly(sc):
    hw = sc.flight.hardware
    drawn = jax.tree.map(lambda a: a[3], draws(sc, zero(sc.montecarlo.dispersion), 5, jnp.arange(CHUNK)))
    for name in ("max_thrust_N", "thruster_direction", "maneuver_dv_m_s"):
        np.testing.assert_array_equal(getattr(drawn, name), getattr(hw, name), err_msg=name)
    member = with_inputs(sc, drawn)
    for a, b in zip(jax.tree.leaves(member.flight), jax.tree.leaves(sc.flight), strict=True):
        np.testing.assert_array_equal(a, b)
    # a campaign of zero sigmas (the same compiled program): every sample is the nominal run, to rounding
    mc0 = fj.monte_carlo(sc, montecarlo=eqx.tree_at(lambda m: m.dispersion, sc.montecarlo,
                                                    zero(sc.montecarlo.dispersion)),
                         chunk=CHUNK, progress=False)
    np.testing.assert_array_equal(mc0.max_thrust_N, np.broadcast_to(hw.max_thrust_N, mc0.max_thrust_N.shape))
    np.testing.assert_array_equal(mc0.maneuver_dv_m_s,
                                  np.broadcast_to(hw.maneuver_dv_m_s, mc0.maneuver_dv_m_s.shape))
    tr = fj.simulate(sc)
    for k in range(CHUNK):
        np.testing.assert_allclose(mc0.propellant_kg[k], np.asarray(tr.mass_kg[0] - tr.mass_kg[-1]), rtol=0,
                                   atol=1e-12)
        np.testing.assert_allclose(mc0.delta_v_m_s[k], np.asarray(tr.delta_v_m_s[-1]), rtol=0, atol=1e-12)


def test_npz_checkpoint_and_host_memory_carry_the_flight_keys(sc, mc, tmp_path, capsys):
    assert list(mc.arrays()) == PLAIN_KEYS + FLIGHT_KEYS
    path = tmp_path / "mc.npz"
    mc.to_npz(path)
    with np.load(path) as data:
        assert data.files == PLAIN_KEYS + FLIGHT_KEYS
    back = fj.MonteCarloResult.load(path)
    for name, value in mc.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), value, err_msg=name)
    ck = tmp_path / "ck"
    first = fj.monte_carlo(sc, chunk=CHUNK, progress=False, checkpoint=ck, keep_checkpoint=True)
    capsys.readouterr()
    again = fj.monte_carlo(sc, chunk=CHUNK, progress=False, checkpoint=ck)
    assert f"resuming: {CHUNK} of {CHUNK} samples already done" in capsys.readouterr().err
    for name, value in first.arrays().items():
        np.testing.assert_array_equal(getattr(again, name), value, err_msg=name)
        np.testing.assert_array_equal(getattr(mc, name), value, err_msg=name)  # the same program: bit for bit
    n, T, J, M = 1, mc.t.shape[0], 6, 1
    per = sum(v[0].nbytes for k, v in mc.arrays().items() if k in PER_SAMPLE + FLIGHT_KEYS)
    assert host_bytes_per_sample(mc) == per + 8 * T * n == 8 * (37 * n + 2) + 12 + 8 * (4 * J + 3 * M + 2) * n \
        + 8 * T * n


def test_summary_has_the_propellant_and_delta_v_lines(mc):
    text = mc.summary()
    for label, x in (("propellant [kg]", mc.propellant_kg[:, 0]), ("delta-v [m/s]", mc.delta_v_m_s[:, 0])):
        vals = [np.mean(x), np.std(x), *np.percentile(x, [5, 50, 95]), np.max(x)]
        assert f"{0:>8} {label:<26} " + " ".join(f"{v:>11.4g}" for v in vals) in text, (label, text)


def test_a_scenario_without_flight_software_has_exactly_the_keys_it_had():
    s = scenario(PLAIN, "plain.toml")
    assert s.flight is None
    res = fj.monte_carlo(s, chunk=CHUNK, progress=False)
    assert res.stepping == "shared"
    assert list(res.arrays()) == PLAIN_KEYS
    for name in FLIGHT_KEYS:
        assert getattr(res, name) is None
    assert res.inputs(0).max_thrust_N is None
    assert "propellant" not in res.summary() and "delta-v" not in res.summary()
    assert host_bytes_per_sample(res) == 8 * (37 + 2) + 4 + 8 + 8 * res.t.shape[0]


@pytest.mark.parametrize(("base", "key"), [
    (PLAIN, "thrust_fraction"), (PLAIN, "thrust_direction_rad"), (PLAIN, "maneuver_fraction"),
    (FLIGHT, "maneuver_pointing_rad"),  # thrusters, but no follower has a manoeuvre (below)
])
def test_a_flight_dispersion_without_its_hardware_is_an_error_naming_the_key(base, key):
    data = copy.deepcopy(base)
    for f in data["followers"]:
        f.pop("maneuvers", None)
    data["montecarlo"]["dispersion"] = {key: 0.01}
    with pytest.raises(fj.ScenarioError) as info:
        fj.scenario_from_dict(data, "mc.toml")
    msg = str(info.value)
    assert msg.startswith(f"mc.toml: montecarlo.dispersion.{key}:") and "\n" not in msg, msg
    data["montecarlo"]["dispersion"] = {key: 0.0}  # not dispersed: nothing to check
    sc = fj.scenario_from_dict(data, "mc.toml")
    # and at the start of a campaign (a [montecarlo] given in Python), before anything is compiled
    bad = eqx.tree_at(lambda m: getattr(m.dispersion, key), sc.montecarlo, jnp.asarray(0.01))
    with pytest.raises(ValueError, match=f"montecarlo.dispersion.{key}: disperses"):
        fj.monte_carlo(sc, montecarlo=bad, progress=False)


HELD = {  # sampled control with a held force and torque (no thrusters, no wheels) and a burn: events common to all
    "orbit": {"semi_major_axis_km": 6878.137, "eccentricity": 0.001},
    "followers": [{"initial": {"position_m": [5.0, -10.0, 2.0]}, "propellant_kg": 1.0,
                   "maneuvers": [{"t_s": 20.0, "dv_m_s": [0.0, 0.01, 0.002], "isp_s": 200.0}]}],
    "control": {"kind": "pd", "position_m": [0.0, 0.0, 0.0], "attitude": [1.0, 0.0, 0.0, 0.0], "period_s": 2.0,
                "latency_s": 0.5, "kp": [0.01, 0.01, 0.01, 1e-5, 1e-5, 1e-5], "kd": [0.3, 0.3, 0.3, 1e-3, 1e-3, 1e-3]},
    "simulation": {"duration_s": 40.0, "output_step_s": 10.0, "rtol": 1e-8, "atol": 1e-8},
    "montecarlo": {"samples": CHUNK, "seed": 3, "dispersion": {"position_m": [0.5, 0.5, 0.5],
                                                             "maneuver_fraction": 0.1, "maneuver_pointing_rad": 0.05}},
}


def test_shared_stepping_runs_held_commands_and_burns_as_independent_stepping_does():
    """Ticks, command starts and burns are events of every sample at once: auto takes shared stepping, whose
    samples agree with independent stepping to the integration tolerance."""
    sc = fj.scenario_from_dict(copy.deepcopy(HELD), "held.toml")
    assert resolve_stepping(sc) == "shared"
    shared = fj.monte_carlo(sc, stepping="shared", group=CHUNK, chunk=CHUNK, progress=False)
    alone = fj.monte_carlo(sc, stepping="independent", chunk=CHUNK, progress=False)
    assert shared.failures == alone.failures == 0
    np.testing.assert_allclose(shared.final_position_m, alone.final_position_m, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(shared.final_velocity_m_s, alone.final_velocity_m_s, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(shared.propellant_kg, alone.propellant_kg, rtol=0, atol=1e-13)  # m0 - m: rounding
    np.testing.assert_allclose(shared.delta_v_m_s, alone.delta_v_m_s, rtol=1e-12)
    assert len(np.unique(shared.delta_v_m_s)) == CHUNK  # each sample's drawn burn
