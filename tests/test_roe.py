"""Relative orbital elements (``formation_jax._orbit.roe``, the scenario key ``followers.initial.roe_m``,
``fj.roe``, ``fj.plots.plot_roe``).

The loader's conversion is held to an independent numpy computation (its own Kepler solve, its own rotation
matrices, its own J2 and drag for the perturbed leader's frame rate); the exact maps to their inverses, to the
linear closed form (a second-order error), to Keplerian invariants along ``fj.simulate`` and to the first-order
J2 drift of the relative e and i vectors; the passive-safety margin to a brute-force minimum.
"""

import functools
import math

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from scipy.interpolate import PchipInterpolator

import formation_jax as fj
from formation_jax._orbit import roe as R
from formation_jax._orbit.kepler import elements_to_eci, true_to_mean

matplotlib.use("Agg")

# constants written out from shared/spec/conventions.md (not imported: the reference stays independent)
MU, R_E, J2, W_E = 3.986004418e14, 6378137.0, 1.08262668e-3, 7.2921150e-5
DEG = math.pi / 180.0
VALLADO = np.array([  # h [km], rho [kg/m^3] (conventions.md)
    (0, 1.225), (25, 3.899e-2), (30, 1.774e-2), (40, 3.972e-3), (50, 1.057e-3), (60, 3.206e-4), (70, 8.770e-5),
    (80, 1.905e-5), (90, 3.396e-6), (100, 5.297e-7), (110, 9.661e-8), (120, 2.438e-8), (130, 8.484e-9),
    (140, 3.845e-9), (150, 2.070e-9), (180, 5.464e-10), (200, 2.789e-10), (250, 7.248e-11), (300, 2.418e-11),
    (350, 9.518e-12), (400, 3.725e-12), (450, 1.585e-12), (500, 6.967e-13), (600, 1.454e-13), (700, 3.614e-14),
    (800, 1.170e-14), (900, 5.245e-15), (1000, 3.019e-15)])
LOG_RHO = PchipInterpolator(VALLADO[:, 0] * 1e3, np.log(VALLADO[:, 1]))

OFF = {"j2": False, "drag": False}
PERTURBED = {"j2": True, "drag": True, "leader": True}


# ----------------------------------------------------------------------------------------------
# The independent reference: numpy only


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _eccentric(M, e):
    E = M if e < 0.8 else math.pi
    for _ in range(50):
        dE = (E - e * math.sin(E) - M) / (1.0 - e * math.cos(E))
        E -= dE
        if abs(dE) < 1e-15:
            break
    return E


def _true_from_mean(M, e):
    E = _eccentric(M, e)
    return 2.0 * math.atan2(math.sqrt(1.0 + e) * math.sin(E / 2), math.sqrt(1.0 - e) * math.cos(E / 2))


def _mean_from_true(nu, e):
    E = 2.0 * math.atan2(math.sqrt(1.0 - e) * math.sin(nu / 2), math.sqrt(1.0 + e) * math.cos(nu / 2))
    return E - e * math.sin(E)


def _eci(a, e, i, raan, argp, nu):
    """ECI state and R_i^l = R_z(omega + nu) R_x(i) R_z(Omega) of a Keplerian orbit."""
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * math.cos(nu))
    R_i_l = _rz(argp + nu) @ _rx(i) @ _rz(raan)
    v_lvlh = [math.sqrt(MU / p) * e * math.sin(nu), math.sqrt(MU / p) * (1.0 + e * math.cos(nu)), 0.0]
    return R_i_l.T @ np.array([r, 0.0, 0.0]), R_i_l.T @ np.array(v_lvlh), R_i_l


def _perturbing(r, v, ballistic):
    """J2 and drag (co-rotating exponential atmosphere) in ECI, conventions.md."""
    rn = np.linalg.norm(r)
    f = -1.5 * J2 * MU * R_E**2 / rn**4
    s = 5.0 * r[2] ** 2 / rn**2
    a = f * np.array([(1.0 - s) * r[0] / rn, (1.0 - s) * r[1] / rn, (3.0 - s) * r[2] / rn])
    v_rel = v - np.cross([0.0, 0.0, W_E], r)
    rho = math.exp(LOG_RHO(rn - R_E))
    return a - 0.5 * rho * ballistic * np.linalg.norm(v_rel) * v_rel


def _a_m(orbit):
    e = orbit.get("eccentricity", 0.2)
    if "semi_major_axis_km" in orbit:
        return orbit["semi_major_axis_km"] * 1e3
    return (R_E + orbit.get("perigee_altitude_km", 250.0) * 1e3) / (1.0 - e)


def reference_relative_state(orbit, roe_m, perturbed=False, ballistic_l=2.2 * 1.0 / 100.0):
    """ROE -> follower elements -> ECI -> LVLH, by hand."""
    a, e = _a_m(orbit), orbit.get("eccentricity", 0.2)
    i, raan, argp, nu = (orbit.get(k, d) * DEG for k, d in (("inclination_deg", 10.0), ("raan_deg", 0.0),
                                                              ("arg_perigee_deg", 0.0), ("true_anomaly_deg", 0.0)))
    u_l = argp + _mean_from_true(nu, e)
    d = np.asarray(roe_m) / a
    d_raan = d[5] / math.sin(i)
    ex, ey = e * math.cos(argp) + d[2], e * math.sin(argp) + d[3]
    e_f, argp_f = math.hypot(ex, ey), math.atan2(ey, ex)
    u_f = u_l + d[1] - d_raan * math.cos(i)
    nu_f = _true_from_mean(u_f - argp_f, e_f)
    r_l, v_l, R_i_l = _eci(a, e, i, raan, argp, nu)
    r_f, v_f, _ = _eci(a * (1.0 + d[0]), e_f, i + d[4], raan + d_raan, argp_f, nu_f)
    h = np.cross(r_l, v_l)
    omega = np.array([0.0, 0.0, np.linalg.norm(h) / np.dot(r_l, r_l)])
    if perturbed:  # the osculating frame turns about e_r too: omega_x = |r| a_h / |h| (conventions.md)
        a_h = np.dot(_perturbing(r_l, v_l, ballistic_l), h / np.linalg.norm(h))
        omega[0] = np.linalg.norm(r_l) * a_h / np.linalg.norm(h)
    p = R_i_l @ (r_f - r_l)
    return p, R_i_l @ (v_f - v_l) - np.cross(omega, p)


def scenario(orbit, roes, perturbations, duration_s=600.0):
    return fj.scenario_from_dict({
        "orbit": orbit, "followers": [{"initial": {"roe_m": list(r)}} for r in roes],
        "perturbations": perturbations, "simulation": {"duration_s": duration_s, "output_step_s": duration_s / 2}})


SEED = {"perigee_altitude_km": 250.0, "eccentricity": 0.2, "inclination_deg": 10.0, "raan_deg": 30.0,
        "arg_perigee_deg": 60.0, "true_anomaly_deg": 40.0}
SSO = {"semi_major_axis_km": 7078.137, "eccentricity": 0.001, "inclination_deg": 98.19, "raan_deg": 120.0,
       "arg_perigee_deg": 90.0, "true_anomaly_deg": -160.0}
INCLINED = {"perigee_altitude_km": 400.0, "eccentricity": 0.01, "inclination_deg": 50.0, "raan_deg": 40.0,
            "arg_perigee_deg": 30.0, "true_anomaly_deg": 80.0}
ROES = ([10.0, -200.0, 100.0, 50.0, 80.0, -120.0], [0.0, 150.0, -60.0, 90.0, 40.0, 70.0])
# two structures for fj.simulate (2 followers, 3 outputs): a Keplerian leader, a perturbed one (J2 + drag)
KEPLER_CASE = (SEED, ROES, OFF, 3000.0)
PERTURBED_CASE = (INCLINED, ROES, PERTURBED, 600.0)


def _freeze(orbit, roes, pert, T):
    return (tuple(orbit.items()), tuple(map(tuple, roes)), tuple(pert.items()), T)


@functools.cache
def _simulated(frozen):
    orbit, roes, pert, T = frozen
    sc = scenario(dict(orbit), [list(r) for r in roes], dict(pert), T)
    return sc, fj.simulate(sc)


def run(case):
    return _simulated(_freeze(*case))


# ----------------------------------------------------------------------------------------------
# The must-show: the loader's conversion against the independent computation


@pytest.mark.parametrize("orbit,perturbations,perturbed", [(SEED, OFF, False), (SSO, {}, False),
                                                           (INCLINED, PERTURBED, True)],
                         ids=["seed-keplerian", "sso-keplerian", "inclined-perturbed-leader"])
def test_roe_m_starts_at_the_independent_relative_state(orbit, perturbations, perturbed):
    sc = scenario(orbit, ROES, perturbations)
    for k, roe_m in enumerate(ROES):
        p_ref, v_ref = reference_relative_state(orbit, roe_m, perturbed)
        p, v = np.asarray(sc.followers.position_m[k]), np.asarray(sc.followers.velocity_m_s[k])
        np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-6)
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-6)
        if perturbed:  # the frame's radial rate matters here: the Keplerian frame would be off by far more
            _, v_kepler = reference_relative_state(orbit, roe_m, perturbed=False)
            assert np.max(np.abs(v_kepler - v_ref)) > 1e-5


@pytest.mark.parametrize("case", [KEPLER_CASE, PERTURBED_CASE], ids=["keplerian", "perturbed-leader"])
def test_roe_of_the_simulation_starts_at_roe_m(case):
    sc, traj = run(case)
    out = fj.roe(sc, traj)
    assert out.shape == (3, 2, 6)
    np.testing.assert_allclose(np.asarray(out[0]), np.asarray(ROES), rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------------------------
# Round trips


_eci_jit = jax.jit(elements_to_eci)
_elements_jit = jax.jit(R.eci_to_elements)
_state_jit = jax.jit(R.relative_state_from_roe)
_roe_jit = jax.jit(R.roe_from_relative_state)

angles = st.floats(-math.pi, math.pi)


@settings(max_examples=25, deadline=None)
@given(a=st.floats(6.7e6, 4.2e7), e=st.floats(0.0, 0.9), inc=st.floats(0.05, math.pi - 0.05), raan=angles,
       argp=angles, nu=angles)
def test_eci_to_elements_inverts_elements_to_eci(a, e, inc, raan, argp, nu):
    a_, e_, i_, raan_, argp_, M_ = (float(x) for x in _elements_jit(*_eci_jit(a, e, inc, raan, argp, nu)))
    wrap = lambda x: (x + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    assert abs(a_ - a) <= 1e-11 * a and abs(e_ - e) <= 1e-12 and abs(i_ - inc) <= 1e-12
    assert abs(wrap(raan_ - raan)) <= 1e-12
    # e cos(omega), e sin(omega) and u = omega + M are defined at every e
    assert abs(e_ * math.cos(argp_) - e * math.cos(argp)) <= 1e-12
    assert abs(e_ * math.sin(argp_) - e * math.sin(argp)) <= 1e-12
    assert abs(wrap(argp_ + M_ - argp - float(true_to_mean(nu, e)))) <= 1e-10
    if e > 1e-6:
        assert abs(wrap(argp_ - argp)) <= 1e-9 and abs(wrap(M_ - float(true_to_mean(nu, e)))) <= 1e-9


leader_elements = dict(a=st.floats(6.7e6, 2.0e7), e=st.floats(0.0, 0.6), inc=st.floats(0.1, math.pi - 0.1),
                       raan=angles, argp=angles, nu=angles)


@settings(max_examples=20, deadline=None)
@given(**leader_elements, roe=st.lists(st.floats(-3000.0, 3000.0), min_size=6, max_size=6),
       wx=st.floats(-2e-6, 2e-6))
def test_roe_and_relative_state_are_inverse(a, e, inc, raan, argp, nu, roe, wx):
    r_l, v_l = _eci_jit(a, e, inc, raan, argp, nu)
    h = np.cross(r_l, v_l)
    omega = jnp.array([wx, 0.0, np.linalg.norm(h) / np.dot(r_l, r_l)])  # a perturbed frame turns about e_r too
    roe = jnp.asarray(roe)
    p, v = _state_jit(r_l, v_l, roe, omega)
    np.testing.assert_allclose(np.asarray(_roe_jit(r_l, v_l, p, v, omega)), np.asarray(roe), rtol=0, atol=1e-6)
    # and the other way round, from a relative state
    p2, v2 = _state_jit(r_l, v_l, _roe_jit(r_l, v_l, 0.7 * p, -v, omega), omega)
    np.testing.assert_allclose(np.asarray(p2), 0.7 * np.asarray(p), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(v2), -np.asarray(v), rtol=0, atol=1e-9)


def test_elements_from_roe_inverts_roe_from_elements():
    el_l = tuple(jnp.asarray(x) for x in (7.1e6, 0.05, 0.9, 0.4, -2.0, 1.3))
    roe = jnp.array([30.0, -400.0, 120.0, -80.0, 60.0, 150.0])
    el_f = R.elements_from_roe(el_l, roe)
    np.testing.assert_allclose(np.asarray(R.roe_from_elements(el_l, el_f)), np.asarray(roe), rtol=0, atol=1e-8)
    # the definition, term by term
    a_l, e_l, i_l, raan_l, argp_l, M_l = el_l
    a_f, e_f, i_f, raan_f, argp_f, M_f = el_f
    du = (argp_f + M_f) - (argp_l + M_l)
    du = (du + math.pi) % (2 * math.pi) - math.pi
    expected = a_l * jnp.stack([(a_f - a_l) / a_l, du + (raan_f - raan_l) * jnp.cos(i_l),
                                e_f * jnp.cos(argp_f) - e_l * jnp.cos(argp_l),
                                e_f * jnp.sin(argp_f) - e_l * jnp.sin(argp_l), i_f - i_l,
                                (raan_f - raan_l) * jnp.sin(i_l)])
    np.testing.assert_allclose(np.asarray(expected), np.asarray(roe), rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------------------------
# The linear closed form and derivatives


CIRCULAR = (7.0e6, 0.0, 0.7, 0.3, 0.0, 1.0)  # a, e = 0 exactly, i, raan, argp, nu: u = 1 rad


def test_the_exact_map_differs_from_the_linear_closed_form_at_second_order():
    r_l, v_l = _eci_jit(*CIRCULAR)
    omega = R.leader_frame_rate(r_l, v_l)
    base = jnp.array([50.0, -300.0, 150.0, -100.0, 120.0, 80.0])
    errs = []
    for s in (1.0, 0.5, 0.25):
        p, v = _state_jit(r_l, v_l, s * base, omega)
        p_lin, v_lin = R.roe_to_lvlh_linear(s * base, CIRCULAR[0], 1.0)
        errs.append((float(jnp.max(jnp.abs(p - p_lin))), float(jnp.max(jnp.abs(v - v_lin)))))
    (ep, ev), (ep2, ev2), (ep4, ev4) = errs
    assert ep < 1e-4 * 300.0 and ev < 1e-4 * 0.3  # second order: about |roe|^2 / a = 0.013 m
    for e1, e2 in ((ep, ep2), (ep2, ep4), (ev, ev2), (ev2, ev4)):
        assert 0.23 < e2 / e1 < 0.27, errs  # halving the ROE quarters the difference


def test_the_jacobian_at_zero_is_the_linear_map_and_regular_at_e_zero():
    # leader and follower both circular (e = 0): the nonsingular elements keep the derivatives defined
    r_l, v_l = _eci_jit(*CIRCULAR)
    omega = R.leader_frame_rate(r_l, v_l)
    state = lambda q: jnp.concatenate(R.relative_state_from_roe(r_l, v_l, q, omega))  # noqa: E731
    jac, jac_rev = jax.jit(lambda q: (jax.jacfwd(state)(q), jax.jacrev(state)(q)))(jnp.zeros(6))
    lin = jax.jacfwd(lambda q: jnp.concatenate(R.roe_to_lvlh_linear(q, CIRCULAR[0], 1.0)))(jnp.zeros(6))
    np.testing.assert_allclose(np.asarray(jac), np.asarray(lin), rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(jac_rev), np.asarray(lin), rtol=0, atol=1e-9)


def test_gradients_match_finite_differences():
    r_l, v_l = _eci_jit(7.2e6, 0.1, 0.9, 0.2, 0.5, 2.0)
    omega = R.leader_frame_rate(r_l, v_l)
    roe = jnp.array([20.0, -150.0, 80.0, -40.0, 60.0, 30.0])
    check_grads(jax.jit(lambda q: R.relative_state_from_roe(r_l, v_l, q, omega)[1]), (roe,), order=1,
                modes=("fwd", "rev"), eps=1e-2)
    p, v = _state_jit(r_l, v_l, roe, omega)
    check_grads(jax.jit(lambda p_, v_: R.roe_from_relative_state(r_l, v_l, p_, v_, omega)), (p, v), order=1,
                modes=("fwd", "rev"), eps=1e-3)


# ----------------------------------------------------------------------------------------------
# Invariants along fj.simulate


def test_keplerian_roe_are_constant_but_dlambda_drifts():
    sc, traj = run(KEPLER_CASE)
    out = np.asarray(fj.roe(sc, traj))
    t = np.asarray(traj.t)
    fixed = [0, 2, 3, 4, 5]
    np.testing.assert_allclose(out[:, :, fixed], out[:1, :, fixed].repeat(3, axis=0), rtol=0, atol=1e-6)
    a = float(sc.orbit.semi_major_axis_m)
    n = math.sqrt(MU / a**3)
    for k, roe_m in enumerate(ROES):
        a_f = a + roe_m[0]
        exact = a * (math.sqrt(MU / a_f**3) - n) * t  # a (n_f - n_l) t: u_f - u_l grows at n_f - n_l
        np.testing.assert_allclose(out[:, k, 1] - out[0, k, 1], exact, rtol=0, atol=1e-5)
        first_order = -1.5 * n * roe_m[0] * t
        np.testing.assert_allclose(out[:, k, 1] - out[0, k, 1], first_order, rtol=1e-4,
                                   atol=1e-5)
    assert abs(out[-1, 0, 1] - out[0, 0, 1]) > 10.0  # the drift is there (about -38 m over 3000 s)


def test_j2_turns_the_relative_e_vector_and_drifts_the_i_vector():
    """Perturbed leader, near-circular, i = 40 deg: over whole orbits the relative e vector turns at the perigee
    rate $\\dot\\omega = \\tfrac34 n J_2 (R_E/a)^2 (5\\cos^2 i - 1)$ and $a\\delta i_y$ grows at
    $\\tfrac32 n J_2 (R_E/a)^2 \\sin^2 i\\; a\\delta i_x$ (the differential nodal drift; D'Amico 2010, Sec. 2.3)."""
    a, inc = R_E + 500e3, 40.0
    n = math.sqrt(MU / a**3)
    T = 2.0 * math.pi / n
    roes = ([0.0, 0.0, 200.0, 0.0, 200.0, 0.0], [0.0, 0.0, 0.0, 200.0, 0.0, 200.0])
    sc, traj = run(({"semi_major_axis_km": a / 1e3, "eccentricity": 0.001, "inclination_deg": inc,
                     "true_anomaly_deg": 30.0}, roes, PERTURBED, 2.0 * T))
    out = np.asarray(fj.roe(sc, traj))
    t = np.asarray(traj.t)
    gamma = n * J2 * (R_E / a) ** 2
    turn = 0.75 * gamma * (5.0 * math.cos(inc * DEG) ** 2 - 1.0) * t
    for k in range(2):
        assert np.max(np.abs(out[-1, k, 2:] - out[0, k, 2:])) > 1.0  # they change
        angle = np.unwrap(np.arctan2(out[:, k, 3], out[:, k, 2]))
        np.testing.assert_allclose(angle - angle[0], turn, rtol=0.05, atol=1e-6)
    drift = 1.5 * gamma * math.sin(inc * DEG) ** 2 * roes[0][4] * t
    np.testing.assert_allclose(out[:, 0, 5] - out[0, 0, 5], drift, rtol=0.05, atol=1e-6)
    assert abs(out[-1, 1, 5] - out[0, 1, 5]) < 0.05 * drift[-1]  # no drift of a diy without a dix


# ----------------------------------------------------------------------------------------------
# Passive safety


def _brute_force_margin(roe):
    u = np.linspace(0.0, 2.0 * np.pi, 200_001)
    p, _ = R.roe_to_lvlh_linear(jnp.asarray(roe), 7.0e6, jnp.asarray(u))
    p = np.asarray(p)
    return float(np.sqrt(np.min(p[:, 0] ** 2 + p[:, 2] ** 2)))


def test_passive_safety_margin_is_the_minimum_radial_normal_separation():
    rng = np.random.default_rng(3)
    for _ in range(12):
        roe = np.concatenate([[0.0], rng.normal(0.0, 300.0, 5)])
        assert float(R.passive_safety_margin(roe)) == pytest.approx(_brute_force_margin(roe), rel=1e-6, abs=1e-9)
    A, B = 300.0, 120.0
    for phi in (0.3, 2.0):
        de, di = A * np.array([np.cos(phi), np.sin(phi)]), B * np.array([np.cos(phi), np.sin(phi)])
        parallel = np.array([0.0, 50.0, *de, *di])
        anti = np.array([0.0, 50.0, *de, *-di])
        perpendicular = np.array([0.0, 50.0, *de, -di[1], di[0]])
        assert float(R.passive_safety_margin(parallel)) == pytest.approx(B, rel=1e-12)
        assert float(R.passive_safety_margin(anti)) == pytest.approx(B, rel=1e-12)
        assert abs(float(R.passive_safety_margin(perpendicular))) < 1e-9
    batch = R.passive_safety_margin(jnp.asarray(np.stack([parallel, perpendicular])))
    assert batch.shape == (2,)


def test_passive_safety_margin_is_finite_and_differentiable_at_degenerate_points():
    equal_parallel = jnp.array([0.0, 0.0, 100.0, 50.0, 100.0, 50.0])
    for roe in (equal_parallel, jnp.zeros(6)):
        g = jax.grad(R.passive_safety_margin)(roe)
        assert np.all(np.isfinite(np.asarray(g)))
    assert float(R.passive_safety_margin(equal_parallel)) == pytest.approx(math.hypot(100.0, 50.0), rel=1e-12)
    assert float(R.passive_safety_margin(jnp.zeros(6))) == 0.0
    check_grads(jax.jit(R.passive_safety_margin), (jnp.array([0.0, 10.0, 150.0, -40.0, 90.0, 60.0]),), order=1,
                modes=("fwd", "rev"), eps=1e-3)


# ----------------------------------------------------------------------------------------------
# The scenario key


def _data(initial, orbit=None):
    return {"orbit": orbit or {"perigee_altitude_km": 400.0},
            "followers": [{"initial": {"position_m": [0.0, -10.0, 0.0]}}, {"initial": initial}],
            "simulation": {"duration_s": 60.0, "output_step_s": 30.0}}


@pytest.mark.parametrize("initial,orbit", [
    ({"roe_m": [0.0] * 6, "position_m": [0.0, -10.0, 0.0]}, None),
    ({"roe_m": [0.0] * 6, "velocity_m_s": [0.0, 0.0, 0.0]}, None),
    ({"roe_m": [0.0] * 5}, None),
    ({"roe_m": [0.0] * 7}, None),
    ({"roe_m": [0.0, float("nan"), 0.0, 0.0, 0.0, 0.0]}, None),
    ({"roe_m": [0.0, 0.0, float("inf"), 0.0, 0.0, 0.0]}, None),
    ({"roe_m": "near"}, None),
    ({"roe_m": [0.0, 0.0, 0.0, True, 0.0, 0.0]}, None),
    ({"roe_m": [-1e8, 0.0, 0.0, 0.0, 0.0, 0.0]}, None),  # a_f <= 0
    ({"roe_m": [0.0, 0.0, 1e7, 0.0, 0.0, 0.0]}, None),  # e_f >= 1
    ({"roe_m": [0.0, 0.0, 2e6, 0.0, 0.0, 0.0]}, None),  # below the surface at t = 0
    ({"roe_m": [0.0, 0.0, 0.0, 0.0, 0.0, 10.0]}, {"perigee_altitude_km": 400.0, "inclination_deg": 0.0}),
], ids=["and-position", "and-velocity", "five", "seven", "nan", "inf", "string", "bool", "a-negative",
        "hyperbolic", "below-surface", "equatorial-diy"])
def test_a_bad_roe_m_is_a_one_line_error_naming_the_key(initial, orbit):
    with pytest.raises(fj.ScenarioError) as info:
        fj.scenario_from_dict(_data(initial, orbit), "roe.toml")
    msg = str(info.value)
    assert "followers[1].initial.roe_m" in msg and "roe.toml" in msg and "\n" not in msg, msg


def test_roe_m_leaves_the_other_form_as_it_was():
    sc = fj.scenario_from_dict(_data({"velocity_m_s": [0.0, 0.01, 0.0]}))  # position defaults, as before
    np.testing.assert_array_equal(np.asarray(sc.followers.position_m[1]), [0.0, -10.0, 0.0])
    sc = fj.scenario_from_dict(_data({"roe_m": [0.0, -10.0, 0.0, 0.0, 0.0, 0.0]}))
    p, v = np.asarray(sc.followers.position_m[1]), np.asarray(sc.followers.velocity_m_s[1])
    # a pure along-track offset, at the leader's perigee (e = 0.2): the same orbit, d M = -10 m / a behind, so
    # d nu = d M (1 + e)^2 / (1 - e^2)^(3/2) and y = r_p d nu = -10 m sqrt((1 + e)/(1 - e)) to first order
    assert p[1] == pytest.approx(-10.0 * math.sqrt(1.2 / 0.8), rel=1e-5)
    assert abs(p[0]) < 1e-4 and abs(p[2]) < 1e-9 and np.all(np.abs(v) < 1e-2)


# ----------------------------------------------------------------------------------------------
# The figure


def test_plot_roe_has_the_e_i_and_margin_panels():
    sc, traj = run(KEPLER_CASE)
    fig = fj.plots.plot_roe(sc, traj)
    ax_e, ax_i, ax_m = fig.axes
    assert "eccentricity" in ax_e.get_title() and "inclination" in ax_i.get_title()
    assert "margin" in ax_m.get_title()
    out = np.asarray(fj.roe(sc, traj))
    np.testing.assert_allclose(ax_e.lines[0].get_xydata(), out[:, 0, 2:4])
    np.testing.assert_allclose(ax_i.lines[0].get_xydata(), out[:, 0, 4:6])
    margin = np.asarray(R.passive_safety_margin(out))
    np.testing.assert_allclose(ax_m.lines[1].get_ydata(), margin[:, 1])
    assert len(ax_m.lines) == 2
    for ax in (ax_e, ax_i):
        assert ax.get_box_aspect() == 1.0
    matplotlib.pyplot.close(fig)
