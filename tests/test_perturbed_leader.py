"""The perturbed leader (``[perturbations] leader = true``, conventions.md "The perturbed leader"): its frame rates
against closed forms and finite differences along an independent propagation, the seed's Keplerian case kept, the
vector field against the Keplerian one, gradients (reverse against central differences, forward against
reverse), Monte Carlo, and the CCSDS OEM read back by an independent reader. The inertial-truth comparison of every
model is ``test_perturbed_leader_truth.py``."""

import copy
import dataclasses
import datetime
import subprocess
import sys

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import (
    DATA,
    assert_forward_matches_reverse,
    assert_reverse_matches_central_differences,
    direction,
    dot,
    loss_of,
)
from inertial_reference import MU, RE, WE, j2_acc, ref_density
from scipy.integrate import solve_ivp

import formation_jax as fj
from formation_jax._io.toml_writer import dumps
from formation_jax._io.trajectory import read_csv
from formation_jax._models.params import model_params
from formation_jax._models.relative.dynamics import formation_vector_field, initial_state
from formation_jax._orbit.leader import frame_rate, osculating_frame
from formation_jax._perturbations.acceleration import perturbing_acceleration

ROUNDING = dict(rtol=1e-10, atol=1e-12)


def _data(**pert):
    data = copy.deepcopy(DATA)
    data["perturbations"].update({"leader": True, "gravity_gradient": True, **pert})
    data["leader"].update({"drag_area_m2": 2.5, "mass_kg": 150.0})
    return data


def _elements_to_eci(a, e, inc, raan, argp, nu):
    """numpy, independent of the package: perifocal state rotated to ECI."""
    p = a * (1 - e * e)
    r = p / (1 + e * np.cos(nu))
    pos = np.array([r * np.cos(nu), r * np.sin(nu), 0.0])
    vel = np.sqrt(MU / p) * np.array([-np.sin(nu), e + np.cos(nu), 0.0])

    def rz(x):
        return np.array([[np.cos(x), -np.sin(x), 0], [np.sin(x), np.cos(x), 0], [0, 0, 1.0]])

    def rx(x):
        return np.array([[1.0, 0, 0], [0, np.cos(x), -np.sin(x)], [0, np.sin(x), np.cos(x)]])

    Q = rz(raan) @ rx(inc) @ rz(argp)
    return Q @ pos, Q @ vel


def _pert(r, v, bal):
    """numpy J2 + drag (the reference's), ECI."""
    vrel = v - np.cross([0, 0, WE], r)
    return j2_acc(r) - 0.5 * ref_density(np.linalg.norm(r) - RE) * bal * np.linalg.norm(vrel) * vrel


# ---------------------------------------------------------------------------------------------- the frame rates


@pytest.mark.parametrize("e", [0.0, 0.2, 0.7])
def test_frame_rate_of_an_unperturbed_orbit_is_the_true_anomaly_rate(e):
    a, nu = 7.2e6, 1.1
    r, v = fj.orbit.elements_to_eci(a, e, 0.9, 0.3, 0.5, nu)
    fr = osculating_frame(r, v, lambda r, v: jnp.zeros(3), MU)
    p = a * (1 - e * e)
    np.testing.assert_allclose(np.asarray(fr.omega), [0, 0, fj.orbit.true_anomaly_rate(p, e, nu)], rtol=1e-13,
                               atol=1e-19)
    np.testing.assert_allclose(np.asarray(fr.omega_dot), [0, 0, fj.orbit.true_anomaly_accel(p, e, nu)],
                               rtol=1e-10, atol=1e-20)


def test_frame_rate_and_its_rate_along_an_independent_propagation():
    """J2 and drag at 300 km: the axes' derivatives give omega (d e_r/dt = omega x e_r, d e_h/dt = omega x e_h), and
    central differences of omega along the orbit give omega_dot (the forward-mode AD term)."""
    bal = 2.2 * 2.0 / 100.0
    r0, v0 = _elements_to_eci(6.678e6, 0.01, 1.7, 0.4, 0.2, 0.3)
    sol = solve_ivp(lambda t, y: np.concatenate([y[3:], -MU * y[:3] / np.linalg.norm(y[:3]) ** 3
                                                 + _pert(y[:3], y[3:], bal)]),
                    (0, 20), np.concatenate([r0, v0]), method="DOP853", rtol=1e-13, atol=1e-9, dense_output=True)
    k = jnp.array([0.0, 0.0, 1.0])

    def a_fn(r, v):
        return perturbing_acceleration(r, v, k, bal, j2=True, drag=True,
                                                                      atmosphere="exponential")

    def axes(t):
        y = sol.sol(t)
        return np.asarray(fj.orbit.lvlh_matrix(jnp.asarray(y[:3]), jnp.asarray(y[3:])))

    def omega(t):
        y = jnp.asarray(sol.sol(t))
        return np.asarray(frame_rate(y[:3], y[3:], a_fn(y[:3], y[3:])))

    t, h = 10.0, 0.5
    fr = osculating_frame(jnp.asarray(sol.sol(t)[:3]), jnp.asarray(sol.sol(t)[3:]), a_fn, MU)
    R = axes(t)
    dR = (-axes(t + 2 * h) + 8 * axes(t + h) - 8 * axes(t - h) + axes(t - 2 * h)) / (12 * h)
    w_eci = R.T @ np.asarray(fr.omega)
    for i in range(3):  # each axis turns with the frame
        np.testing.assert_allclose(dR[i], np.cross(w_eci, R[i]), rtol=0, atol=1e-9 * np.linalg.norm(w_eci))
    assert abs(float(fr.omega[0])) > 1e-7, "the out-of-plane rate is there to be checked"
    np.testing.assert_allclose(w_eci @ R[0], float(fr.omega[0]), rtol=1e-6)  # omega_x: the e_h rate about e_r
    d_omega = (-omega(t + 2 * h) + 8 * omega(t + h) - 8 * omega(t - h) + omega(t - 2 * h)) / (12 * h)
    np.testing.assert_allclose(np.asarray(fr.omega_dot), R @ (R.T @ d_omega), rtol=1e-5, atol=1e-14)


def test_perturbed_vector_field_with_nothing_perturbing_equals_the_keplerian_one():
    """The osculating-frame equations (frame rate omega_l, rotating-frame eq. 19) reduce to the seed's."""
    data = copy.deepcopy(DATA)
    data["perturbations"] = {"j2": False, "drag": False}
    sc = fj.scenario_from_dict(data)
    prm_k = model_params(sc)
    prm_p = dataclasses.replace(prm_k, leader=True)
    fk = formation_vector_field(0.0, initial_state(sc, prm_k), (prm_k, None))
    fp = formation_vector_field(0.0, initial_state(sc, prm_p), (prm_p, None))
    for name in ("p", "v", "q", "w", "q_l", "w_l"):
        np.testing.assert_allclose(np.asarray(getattr(fp, name)), np.asarray(getattr(fk, name)), rtol=1e-12,
                                   atol=1e-17, err_msg=name)


def test_leader_true_with_every_perturbation_off_is_the_keplerian_run():
    data = copy.deepcopy(DATA)
    data["perturbations"] = {"j2": False, "drag": False, "gravity_gradient": False}
    kepler = fj.simulate(fj.scenario_from_dict(data))
    data["perturbations"]["leader"] = True
    same = fj.simulate(fj.scenario_from_dict(data))
    for name in ("p", "v", "q", "w", "nu", "q_l", "w_l", "r_l", "v_l", "omega_l"):
        np.testing.assert_array_equal(np.asarray(getattr(same, name)), np.asarray(getattr(kepler, name)))


def test_the_leader_drag_matters_and_leader_false_ignores_its_area():
    data = _data()
    a = fj.simulate(fj.scenario_from_dict(data))
    data["leader"]["drag_area_m2"] = 5.0
    b = fj.simulate(fj.scenario_from_dict(data))
    assert np.max(np.abs(np.asarray(a.p - b.p))) > 0.1  # differential drag: metres over 600 s at 300 km
    data["perturbations"]["leader"] = False
    c = fj.simulate(fj.scenario_from_dict(data))
    data["leader"]["drag_area_m2"] = 2.5
    d = fj.simulate(fj.scenario_from_dict(data))
    np.testing.assert_array_equal(np.asarray(c.p), np.asarray(d.p))


# ---------------------------------------------------------------------------------------------- gradients


@pytest.fixture(scope="module")
def scenario():
    return fj.scenario_from_dict(_data(), "perturbed-leader-gradient")


@pytest.fixture(scope="module")
def primal():
    return eqx.filter_jit(lambda sc: loss_of(fj.simulate(sc)))


@pytest.fixture(scope="module")
def reverse_grad(scenario):
    """By fj.DiscreteAdjoint, whose transposed steps are the package's own code (diffrax's default adjoint is JAX's
    transposition of the solver loop: equal to this one to rounding, tests/test_adjoint.py, at three times the
    tracing and compiling), checked below against central differences and forward mode."""
    return eqx.filter_jit(jax.grad(lambda sc: loss_of(fj.simulate(sc, adjoint=fj.DiscreteAdjoint()))))(scenario)


GRADIENT_CASES = {
    "leader drag area and mass": (lambda p: ".leader.drag_area" in p or ".leader.mass" in p, 1e-4),
    "leader inertia and rate": (lambda p: ".leader.inertia" in p or ".leader.angular" in p, 1e-5),
    "orbit elements": (lambda p: ".orbit." in p, 1e-6),
    "everything": (lambda p: True, 1e-6),
}


@pytest.mark.parametrize("name", list(GRADIENT_CASES))
def test_reverse_mode_matches_central_differences(name, scenario, primal, reverse_grad):
    select, h = GRADIENT_CASES[name]
    assert_reverse_matches_central_differences(scenario, primal, reverse_grad, select, h, seed=len(name))


def test_forward_mode_matches_reverse_mode(scenario, reverse_grad):
    assert_forward_matches_reverse(scenario, reverse_grad)


# ---------------------------------------------------------------------------------------------- Monte Carlo


def test_monte_carlo_with_a_perturbed_leader():
    data = _data()
    data["simulation"].update({"rtol": 1e-10, "atol": 1e-10})
    data["montecarlo"] = {"seed": 3, "dispersion": {"position_m": [1.0, 1.0, 1.0], "drag_coefficient": 0.2,
                                                     "leader_drag_area_fraction": 0.3}}
    sc = fj.scenario_from_dict(data)
    big = fj.monte_carlo(sc, samples=4, chunk=2, progress=False)
    small = fj.monte_carlo(sc, samples=2, chunk=2, progress=False)
    np.testing.assert_array_equal(big.final_position_m[:2], small.final_position_m)  # same program, same samples
    areas = np.asarray(big.leader_drag_area_m2)
    assert len(set(areas.tolist())) == 4 and np.all(areas > 0)
    for k in (0, 3):  # each sample is the simulation of its own scenario (another program: to rounding)
        tr = fj.simulate(big.member_scenario(sc, k))
        np.testing.assert_allclose(big.final_position_m[k], np.asarray(tr.p[-1]), **ROUNDING)
        assert float(big.member_scenario(sc, k).leader.drag_area_m2) == areas[k]
    with pytest.raises(ValueError, match="shared"):
        fj.monte_carlo(sc, samples=2, progress=False, stepping="shared")


# ---------------------------------------------------------------------------------------------- CCSDS OEM


def _read_oem(path):
    from ccsds_ndm.ndm_io import NdmIo

    segments = []
    for seg in NdmIo().from_path(str(path)).body.segment:
        m = seg.metadata
        states = seg.data.state_vector
        epochs = [datetime.datetime.fromisoformat(s.epoch).replace(tzinfo=datetime.UTC) for s in states]
        rv = np.array([[s.x.value, s.y.value, s.z.value, s.x_dot.value, s.y_dot.value, s.z_dot.value]
                       for s in states]) * 1e3
        segments.append(dict(name=m.object_name, frame=m.ref_frame, center=m.center_name, time=m.time_system,
                             epochs=epochs, r=rv[:, :3], v=rv[:, 3:]))
    return segments


@pytest.mark.parametrize("leader", [False, True])
def test_oem_from_the_command_reads_back_as_the_csv(tmp_path, leader):
    data = _data() if leader else copy.deepcopy(DATA)
    data["orbit"]["epoch"] = "2026-06-01T00:00:00Z"
    data["followers"].append({"drag_area_m2": 0.3, "initial": {"position_m": [-20.0, 200.0, 30.0]}})
    data["simulation"]["output_step_s"] = 120.0
    path = tmp_path / "s.toml"
    path.write_text(dumps(data))
    out = subprocess.run([sys.executable, "-m", "formation_jax", "simulate", str(path), "--out",
                          str(tmp_path / "t.csv"), "--oem", str(tmp_path / "o" / "f.oem"), "--no-plots",
                          "--no-progress"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    segs = _read_oem(tmp_path / "o" / "f.oem")
    assert [s["name"] for s in segs] == ["leader", "follower-0", "follower-1"]
    # the oem package reads it too once its one-object check is lifted (docs/concepts.md)
    from oem import OrbitEphemerisMessage
    from oem.base import ConstraintSpecification

    class FormationOEM(OrbitEphemerisMessage):
        _constraint_spec = ConstraintSpecification()

    other = FormationOEM.open(str(tmp_path / "o" / "f.oem")).segments
    assert [seg.metadata["OBJECT_NAME"] for seg in other] == [s["name"] for s in segs]
    for seg, mine in zip(other, segs, strict=True):
        np.testing.assert_allclose(np.array([st.position for st in seg.states]) * 1e3, mine["r"], rtol=1e-14)
    assert all(s["frame"] == "EME2000" and s["center"] == "EARTH" and s["time"] == "UTC" for s in segs)
    csv = read_csv(tmp_path / "t.csv")
    epoch = datetime.datetime(2026, 6, 1, tzinfo=datetime.UTC)
    for s in segs:
        assert s["epochs"][0] == epoch
        assert [(e - epoch).total_seconds() for e in s["epochs"]] == pytest.approx(csv["t"], abs=1e-6)
    o = data["orbit"]
    a = (RE + o["perigee_altitude_km"] * 1e3) / (1 - o["eccentricity"])
    deg = np.pi / 180
    r0, v0 = _elements_to_eci(a, o["eccentricity"], o["inclination_deg"] * deg, o["raan_deg"] * deg,
                              o["arg_perigee_deg"] * deg, o["true_anomaly_deg"] * deg)
    lead = segs[0]
    np.testing.assert_allclose(lead["r"][0], r0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(lead["v"][0], v0, rtol=0, atol=1e-9)
    bal_l = 2.2 * 2.5 / 150.0
    for k, seg in enumerate(segs[1:]):
        for i in range(len(csv["t"])):
            r_l, v_l = lead["r"][i], lead["v"][i]
            h = np.cross(r_l, v_l)
            R = np.stack([r_l / np.linalg.norm(r_l), np.cross(h, r_l) / np.linalg.norm(np.cross(h, r_l)),
                          h / np.linalg.norm(h)])
            a_h = _pert(r_l, v_l, bal_l) @ R[2] if leader else 0.0
            omega = np.array([np.linalg.norm(r_l) * a_h / np.linalg.norm(h), 0.0, np.linalg.norm(h) / (r_l @ r_l)])
            p = R @ (seg["r"][i] - r_l)
            v = R @ (seg["v"][i] - v_l) - np.cross(omega, p)
            np.testing.assert_allclose(p, csv["p"][i, k], rtol=0, atol=1e-3)
            np.testing.assert_allclose(v, csv["v"][i, k], rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------- control


def test_tracking_cost_and_its_gradient_with_a_perturbed_leader():
    """The controller sees the perturbed leader's frame (its feed-forward uses omega_l); the cost's default reverse
    mode (DiscreteAdjoint) agrees with forward mode, and the cost is not the Keplerian leader's."""
    import tomllib
    from pathlib import Path

    data = tomllib.loads((Path(__file__).resolve().parent.parent / "examples" / "seed_tuning.toml").read_text())
    data["tuning"]["horizon_s"] = 300.0
    data["perturbations"].update({"leader": True})
    sc = fj.scenario_from_dict(data)
    J, g = eqx.filter_jit(jax.value_and_grad(fj.tracking_cost))(sc)
    d = direction(sc, lambda p: ".control.k" in p or ".leader." in p, seed=2)
    fwd = eqx.filter_jit(lambda s, d: jax.jvp(lambda s: fj.tracking_cost(s, adjoint=diffrax.ForwardMode()),
                                              (s,), (d,))[1])(sc, d)
    np.testing.assert_allclose(float(fwd), float(dot(g, d)), rtol=1e-8)
    data["perturbations"]["leader"] = False
    J_kepler = eqx.filter_jit(fj.tracking_cost)(fj.scenario_from_dict(data))
    assert abs(float(J) - float(J_kepler)) > 1e-9 * abs(float(J))


# ---------------------------------------------------------------------------------------------- the new keys


@pytest.mark.parametrize("section, key, value, message", [
    ("orbit", "epoch", "yesterday", "orbit.epoch"),
    ("orbit", "epoch", 2026, "orbit.epoch"),
    ("leader", "drag_area_m2", -1.0, "leader.drag_area_m2"),
    ("leader", "drag_area_m2", "big", "leader.drag_area_m2"),
    ("perturbations", "leader", "yes", "perturbations.leader"),
    ("montecarlo.dispersion", "leader_drag_area_fraction", -0.1, "leader_drag_area_fraction"),
])
def test_bad_values_of_the_new_keys_name_the_key(section, key, value, message):
    data = copy.deepcopy(DATA)
    if section == "montecarlo.dispersion":
        data["montecarlo"] = {"dispersion": {key: value}}
    else:
        data[section][key] = value
    with pytest.raises(fj.ScenarioError, match=message.replace(".", r"\.")):
        fj.scenario_from_dict(data, "bad.toml")


def test_epoch_forms():
    from formation_jax._scenario import parse_epoch

    utc = datetime.datetime(2026, 6, 1, 0, 0, tzinfo=datetime.UTC)
    assert parse_epoch("2026-06-01T00:00:00Z") == utc
    assert parse_epoch("2026-06-01T02:00:00+02:00") == utc  # an offset is converted to UTC
    assert parse_epoch("2026-06-01T00:00:00") == utc  # no offset: UTC
    data = copy.deepcopy(DATA)
    assert fj.scenario_from_dict(data).orbit.epoch == "2000-01-01T12:00:00Z"
