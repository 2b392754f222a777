"""Kepler orbit functions: anomalies, rates, ECI state, LVLH frame."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from formation_jax import orbit as O

MU = 3.986004418e14


@pytest.mark.parametrize("e", [0.0, 0.2, 0.7, 0.95, 0.999])
def test_kepler_solver_against_brentq(e):
    Ms = np.linspace(-3 * np.pi, 5 * np.pi, 41)
    E = np.asarray(jax.vmap(lambda M: O.solve_kepler(M, e))(jnp.asarray(Ms)))
    for M, Ei in zip(Ms, E, strict=True):
        k = np.floor((M + np.pi) / (2 * np.pi))
        Mr = M - 2 * np.pi * k
        ref = brentq(lambda x, Mr=Mr: x - e * np.sin(x) - Mr, -np.pi - 1, np.pi + 1, xtol=1e-15)
        assert abs(Ei - (ref + 2 * np.pi * k)) < 1e-12
    # and the residual of Kepler's equation
    np.testing.assert_allclose(E - e * np.sin(E), Ms, atol=1e-12)


def test_kepler_gradients_implicit():
    check_grads(O.solve_kepler, (1.3, 0.4), order=1, modes=("fwd", "rev"))
    check_grads(O.mean_to_true, (2.5, 0.7), order=1, modes=("fwd", "rev"))


def test_anomaly_roundtrips():
    nu = jnp.linspace(-3.0, 3.0, 13)
    for e in (0.0, 0.3, 0.8):
        np.testing.assert_allclose(O.mean_to_true(O.true_to_mean(nu, e), e), nu, atol=1e-12)
        np.testing.assert_allclose(O.eccentric_to_true(O.true_to_eccentric(nu, e), e), nu, atol=1e-12)


@pytest.mark.parametrize("e", [0.0, 0.2, 0.7])
def test_rates_are_time_derivatives(e):
    a = 7.5e6
    p = O.semi_latus_rectum(a, e)
    nu0 = 0.4
    nu_t = lambda t: O.true_anomaly_at(t, a, e, nu0)  # noqa: E731
    for t in (0.0, 500.0, 3000.0):
        nu = nu_t(t)
        np.testing.assert_allclose(jax.grad(nu_t)(t), O.true_anomaly_rate(p, e, nu), rtol=1e-11)
        nudd = jax.grad(jax.grad(nu_t))(t)
        np.testing.assert_allclose(nudd, O.true_anomaly_accel(p, e, nu), rtol=1e-8, atol=1e-20)
        r_t = lambda t: O.orbit_radius(p, e, nu_t(t))  # noqa: E731
        np.testing.assert_allclose(jax.grad(r_t)(t), O.radius_rate(p, e, nu), rtol=1e-10, atol=1e-9)


def test_eci_state_and_lvlh_frame():
    a, e, inc, raan, argp, nu = 8.0e6, 0.3, 0.9, 1.2, -0.7, 2.1
    r, v = O.elements_to_eci(a, e, inc, raan, argp, nu)
    r, v = np.asarray(r), np.asarray(v)
    # vis-viva and angular momentum
    np.testing.assert_allclose(np.dot(v, v), MU * (2 / np.linalg.norm(r) - 1 / a), rtol=1e-13)
    h = np.cross(r, v)
    np.testing.assert_allclose(np.dot(h, h), MU * a * (1 - e * e), rtol=1e-13)
    e_r, e_t, e_h = (np.asarray(x) for x in O.lvlh_basis(raan, inc, argp, nu))
    np.testing.assert_allclose(e_r, r / np.linalg.norm(r), atol=1e-15)
    np.testing.assert_allclose(e_h, h / np.linalg.norm(h), atol=1e-15)
    np.testing.assert_allclose(e_t, np.cross(e_h, e_r), atol=1e-15)
    # R_i^l against scipy: passive z-x-z rotations = transpose of the active extrinsic ones
    R_ref = Rotation.from_euler("ZXZ", [raan, inc, argp + nu]).as_matrix().T
    np.testing.assert_allclose(O.R_i_l(raan, inc, argp, nu), R_ref, atol=1e-15)
    np.testing.assert_allclose(O.eci_z_in_lvlh(inc, argp, nu), R_ref[:, 2], atol=1e-15)
    # eccentricity vector points to perigee: angle nu from r
    evec = np.cross(v, h) / MU - r / np.linalg.norm(r)
    np.testing.assert_allclose(np.linalg.norm(evec), e, rtol=1e-12)
    np.testing.assert_allclose(np.dot(evec, r) / (e * np.linalg.norm(r)), np.cos(nu), rtol=1e-12)


def test_elements_to_eci_grads():
    check_grads(lambda a, e: O.elements_to_eci(a, e, 0.3, 0.2, 0.1, 0.5)[1], (7e6, 0.1), order=1,
                modes=("fwd", "rev"), rtol=1e-6)


def test_anomalies_keep_counting_revolutions():
    a, e = 7.5e6, 0.3
    period = 2 * np.pi / float(O.mean_motion(a))
    ts = jnp.linspace(0.0, 2.5 * period, 101)
    nu = jax.vmap(lambda t: O.true_anomaly_at(t, a, e, 0.2))(ts)
    assert np.all(np.diff(np.asarray(nu)) > 0)
    np.testing.assert_allclose(O.true_anomaly_at(period, a, e, 0.2), 0.2 + 2 * np.pi, rtol=1e-12)
    E = jnp.linspace(-7.0, 13.0, 201)
    np.testing.assert_allclose(O.true_to_eccentric(O.eccentric_to_true(E, e), e), E, atol=1e-12)
    # agrees with the textbook half-angle formula modulo 2 pi
    nu_h = 2 * np.arctan(np.sqrt((1 + e) / (1 - e)) * np.tan(np.asarray(E) / 2))
    d = np.mod(np.asarray(O.eccentric_to_true(E, e)) - nu_h + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(d, 0.0, atol=1e-12)


def test_sincos_and_keplerian_rates_match_the_closed_forms():
    """``keplerian_rates`` (one sine-cosine pair, the single-rate functions pick from it) against the closed forms in
    numpy, with derivatives against central differences; ``sincos``'s tangent rule; ``eci_z_in_lvlh`` by angle
    addition against the direct $\\sin(\\omega + \\nu)$, $\\cos(\\omega + \\nu)$."""
    from formation_jax._orbit import kepler as K

    p, e, mu = 7.2e6, 0.2, K.MU_EARTH

    def closed(nu):
        g = 1.0 + e * np.cos(nu)
        return np.array([p / g, np.sqrt(mu / p) * e * np.sin(nu), np.sqrt(mu / p**3) * g**2,
                         -2.0 * (mu / p**3) * e * np.sin(nu) * g**3])

    for nu in (0.0, 0.7, 2.9, -1.3, 40.0):
        got = np.array(K.keplerian_rates(p, e, nu, mu)[:4])
        np.testing.assert_allclose(got, closed(nu), rtol=1e-14, atol=1e-30)
        singles = [K.orbit_radius(p, e, nu), K.radius_rate(p, e, nu, mu), K.true_anomaly_rate(p, e, nu, mu),
                   K.true_anomaly_accel(p, e, nu, mu)]
        np.testing.assert_array_equal(np.array(singles), got)
        d_got = jax.jacfwd(lambda x: jnp.stack(K.keplerian_rates(p, e, x, mu)[:4]))(nu)
        h = 1e-6
        np.testing.assert_allclose(d_got, (closed(nu + h) - closed(nu - h)) / (2 * h), rtol=1e-7, atol=1e-30)
        g = jax.grad(lambda x: K.sincos(x)[0] * 3.0 + K.sincos(x)[1] ** 2)(nu)
        np.testing.assert_allclose(g, 3.0 * np.cos(nu) - 2.0 * np.cos(nu) * np.sin(nu), rtol=1e-14, atol=1e-15)
        inc, argp = 0.9, 1.7
        u = argp + nu
        np.testing.assert_allclose(K.eci_z_in_lvlh(inc, argp, nu),
                                   [np.sin(inc) * np.sin(u), np.sin(inc) * np.cos(u), np.cos(inc)], rtol=0, atol=1e-14)
