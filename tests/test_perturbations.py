"""J2, drag and the smooth exponential atmosphere."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.interpolate import PchipInterpolator

from formation_jax import perturbations as P
from formation_jax._perturbations.atmosphere import BASE_ALTITUDES_M, BASE_DENSITIES, LOG_DENSITY_SLOPES

MU, RE, J2, WE = 3.986004418e14, 6378137.0, 1.08262668e-3, 7.2921150e-5


def test_density_table_and_check_values():
    np.testing.assert_allclose(jax.vmap(P.density)(jnp.asarray(BASE_ALTITUDES_M)), BASE_DENSITIES, rtol=1e-13)
    np.testing.assert_allclose(P.density(275e3), 4.08219e-11, rtol=1e-5)
    np.testing.assert_allclose(P.density(1500e3), 3.56325e-16, rtol=1e-5)


def test_density_matches_scipy_pchip():
    pchip = PchipInterpolator(BASE_ALTITUDES_M, np.log(BASE_DENSITIES))
    np.testing.assert_allclose(pchip.derivative()(BASE_ALTITUDES_M), LOG_DENSITY_SLOPES, rtol=1e-12, atol=1e-22)
    h = np.linspace(0.0, 1000e3, 2001)
    np.testing.assert_allclose(jax.vmap(P.log_density)(jnp.asarray(h)), pchip(h), rtol=1e-13, atol=1e-12)
    # linear continuation outside the table with the end slopes
    for h0, hk, d in ((-5e3, 0.0, LOG_DENSITY_SLOPES[0]), (1400e3, 1000e3, LOG_DENSITY_SLOPES[-1])):
        np.testing.assert_allclose(P.log_density(h0), pchip(hk) + d * (h0 - hk), rtol=1e-13)


def test_log_density_is_C1():
    dlog = jax.grad(P.log_density)
    for hk in BASE_ALTITUDES_M:
        left, right = dlog(hk - 1e-3), dlog(hk + 1e-3)
        scale = abs(float(dlog(hk))) + 1e-12
        assert abs(float(left - right)) < 1e-4 * scale, hk
    # and the derivative at the knots equals the PCHIP slopes
    np.testing.assert_allclose(jax.vmap(dlog)(jnp.asarray(BASE_ALTITUDES_M[1:-1])), LOG_DENSITY_SLOPES[1:-1],
                               rtol=1e-10)


def _j2_eci(r):
    x, y, z = r
    rn = np.linalg.norm(r)
    c = -1.5 * J2 * MU * RE**2 / rn**4
    f = 5 * z * z / rn**2
    return c * np.array([(1 - f) * x / rn, (1 - f) * y / rn, (3 - f) * z / rn])


@pytest.mark.parametrize("r", [[7e6, 1e6, 2e6], [-3e6, 5e6, -4e6], [6.6e6, 0.0, 0.0]])
def test_j2_is_gradient_of_potential_and_matches_eci_formula(r):
    r = jnp.asarray(r)
    k = jnp.asarray([0.0, 0.0, 1.0])
    a = P.j2_acceleration(r, k)
    np.testing.assert_allclose(a, jax.grad(P.j2_potential)(r, k), rtol=1e-13)
    np.testing.assert_allclose(a, _j2_eci(np.asarray(r)), rtol=1e-13)


def test_j2_frame_free():
    # rotate everything: the acceleration rotates with it
    from scipy.spatial.transform import Rotation

    R = jnp.asarray(Rotation.random(random_state=3).as_matrix())
    r = jnp.asarray([7e6, 1e6, 2e6])
    k = jnp.asarray([0.0, 0.0, 1.0])
    np.testing.assert_allclose(P.j2_acceleration(R @ r, R @ k), R @ P.j2_acceleration(r, k), rtol=1e-12)


def test_drag():
    r = jnp.asarray([RE + 300e3, 0.0, 0.0])
    v = jnp.asarray([0.0, 7700.0, 100.0])
    k = jnp.asarray([0.0, 0.0, 1.0])
    a = P.drag_acceleration(r, v, k, 0.022)
    vrel = np.asarray(v) - np.cross([0, 0, WE], np.asarray(r))
    expected = -0.5 * float(P.density(300e3)) * 0.022 * np.linalg.norm(vrel) * vrel
    np.testing.assert_allclose(a, expected, rtol=1e-13)
    # zero relative wind: zero acceleration and finite gradient
    v0 = WE * jnp.cross(k, r)
    assert float(jnp.linalg.norm(P.drag_acceleration(r, v0, k, 0.022))) == 0.0
    g = jax.jacfwd(P.drag_acceleration, argnums=1)(r, v0, k, 0.022)
    assert np.all(np.isfinite(np.asarray(g)))
    check_grads(lambda v, b: P.drag_acceleration(r, v, k, b), (v, 0.02), order=1, modes=("fwd", "rev"))


def test_gravity_gradient_torque():
    J = jnp.diag(jnp.asarray([1.0, 2.0, 3.0]))
    rb = jnp.asarray([7e6, 0.0, 0.0])
    # along a principal axis: no torque
    np.testing.assert_allclose(P.gravity_gradient_torque(rb, J), 0.0, atol=1e-20)
    rb = jnp.asarray([7e6, 7e6, 0.0]) / np.sqrt(2)
    tau = P.gravity_gradient_torque(rb, J)
    # 3 mu / r^3 * (J2 - J1) * cx cy about z, cx = cy = 1/sqrt(2)
    np.testing.assert_allclose(tau, [0.0, 0.0, 3 * MU / 7e6**3 * (2.0 - 1.0) * 0.5], rtol=1e-12, atol=1e-25)
