"""Quaternion functions against scipy.spatial.transform.Rotation (scalar-last there)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from formation_jax import quaternion as Q

RNG = np.random.default_rng(0)
QS = Rotation.random(16, random_state=1)
VS = RNG.normal(size=(16, 3))


def to_scalar_first(r):
    x = r.as_quat()
    return np.concatenate([x[..., 3:], x[..., :3]], axis=-1)


def test_matrix_matches_scipy():
    q = jnp.asarray(to_scalar_first(QS))
    np.testing.assert_allclose(Q.quat_to_matrix(q), QS.as_matrix(), atol=1e-14)
    np.testing.assert_allclose(Q.quat_rotate(q, VS), QS.apply(VS), atol=1e-13)
    np.testing.assert_allclose(Q.quat_rotate_inverse(q, VS), QS.inv().apply(VS), atol=1e-13)


def test_product_is_composition():
    a, b = QS[:8], QS[8:]
    qa, qb = jnp.asarray(to_scalar_first(a)), jnp.asarray(to_scalar_first(b))
    qab = Q.quat_multiply(qa, qb)
    # R(q_a * q_b) = R(q_a) R(q_b): q_{a,c} = q_{a,b} * q_{b,c}
    np.testing.assert_allclose(Q.quat_to_matrix(qab), (a * b).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(Q.quat_multiply(qa, Q.quat_conjugate(qa)),
                               np.tile([1.0, 0, 0, 0], (8, 1)), atol=1e-15)


def test_from_matrix_roundtrip_all_branches():
    # include rotations by pi about each axis (eta = 0) and near-identity
    mats = np.concatenate([QS.as_matrix(), Rotation.from_rotvec(
        np.pi * np.eye(3)).as_matrix(), Rotation.from_rotvec([[1e-9, 0, 0]]).as_matrix()])
    q = Q.quat_from_matrix(jnp.asarray(mats))
    np.testing.assert_allclose(Q.quat_to_matrix(q), mats, atol=1e-14)
    assert np.all(np.asarray(q[:, 0]) >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)


def test_T_and_A():
    q = jnp.asarray(to_scalar_first(QS))
    w = jnp.asarray(VS)
    T = Q.quat_T(q)
    np.testing.assert_allclose(jnp.swapaxes(T, -1, -2) @ T, np.broadcast_to(np.eye(3) / 4, (16, 3, 3)),
                               atol=1e-15)
    A = Q.quat_A(w)
    np.testing.assert_allclose(A, -jnp.swapaxes(A, -1, -2), atol=0)
    dq1 = jnp.einsum("nij,nj->ni", T, w)
    dq2 = 0.5 * jnp.einsum("nij,nj->ni", A, q)
    np.testing.assert_allclose(dq1, dq2, atol=1e-15)
    np.testing.assert_allclose(Q.quat_derivative(q, w), dq1, atol=1e-15)
    # dq/dt = 1/2 q * [0, w] (body rate), the Hamilton-product form
    wq = jnp.concatenate([jnp.zeros((16, 1)), w], axis=-1)
    np.testing.assert_allclose(dq1, 0.5 * Q.quat_multiply(q, wq), atol=1e-15)


def test_kinematics_integrates_to_scipy_rotation():
    # constant body rate: q(t) = q0 * exp(w t / 2)
    q0 = jnp.asarray(to_scalar_first(QS[0]))
    w = jnp.asarray([0.3, -0.2, 0.5])
    dt, n = 1e-3, 1000

    def step(q, _):
        k1 = Q.quat_derivative(q, w)
        k2 = Q.quat_derivative(q + 0.5 * dt * k1, w)
        k3 = Q.quat_derivative(q + 0.5 * dt * k2, w)
        k4 = Q.quat_derivative(q + dt * k3, w)
        return q + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    q1, _ = jax.lax.scan(step, q0, None, length=n)
    expected = QS[0] * Rotation.from_rotvec(np.asarray(w) * dt * n)
    assert float(Q.attitude_error_angle(q1, jnp.asarray(to_scalar_first(expected)))) < 1e-10


def test_error_angle_and_sign():
    q1 = jnp.asarray(to_scalar_first(QS[:8]))
    q2 = jnp.asarray(to_scalar_first(QS[8:]))
    expected = (QS[:8].inv() * QS[8:]).magnitude()
    np.testing.assert_allclose(Q.attitude_error_angle(q1, q2), expected, atol=1e-12)
    np.testing.assert_allclose(Q.attitude_error_angle(q1, -q2), expected, atol=1e-12)  # q ~ -q
    np.testing.assert_allclose(Q.attitude_error_angle(q1, q1), 0.0, atol=1e-7)
    c = Q.quat_canonical(-q1)
    assert np.all(np.asarray(c[:, 0]) >= 0)
    np.testing.assert_allclose(Q.quat_to_matrix(c), Q.quat_to_matrix(q1), atol=1e-15)


def test_normalize():
    q = jnp.asarray([2.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(Q.quat_normalize(q), [1.0, 0, 0, 0])


def test_euler_matches_scipy():
    q = jnp.asarray(to_scalar_first(QS))
    # R = Rz(psi) Ry(theta) Rx(phi): scipy's intrinsic "ZYX" gives [psi, theta, phi]
    zyx = QS.as_euler("ZYX")
    np.testing.assert_allclose(Q.quat_to_euler(q), zyx[:, ::-1], atol=1e-12)


def test_rotation_vector():
    phi = jnp.asarray(VS)
    np.testing.assert_allclose(Q.quat_to_matrix(Q.quat_from_rotation_vector(phi)),
                               Rotation.from_rotvec(VS).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(Q.quat_from_rotation_vector(jnp.zeros(3)), [1.0, 0, 0, 0])
    g = jax.jacfwd(Q.quat_from_rotation_vector)(jnp.zeros(3))
    np.testing.assert_allclose(g, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-12)


def test_stabilization_pulls_to_unit_norm():
    q = jnp.asarray([1.01, 0.0, 0.0, 0.0])
    dq = Q.quat_derivative(q, jnp.zeros(3), stabilization=0.1)
    assert float(dq[0]) < 0.0  # norm > 1 shrinks
    assert float(jnp.abs(Q.quat_derivative(Q.quat_normalize(q), jnp.ones(3), 0.1) @ Q.quat_normalize(q))) < 1e-15


@pytest.mark.parametrize("fn", [Q.quat_multiply, lambda a, b: Q.quat_rotate(a, b[1:])])
def test_grads(fn):
    a = jnp.asarray(to_scalar_first(QS[0]))
    b = jnp.asarray(to_scalar_first(QS[1]))
    check_grads(fn, (a, b), order=1, modes=("fwd", "rev"))


def test_grads_error_angle_and_from_matrix():
    a = jnp.asarray(to_scalar_first(QS[0]))
    b = jnp.asarray(to_scalar_first(QS[1]))
    check_grads(Q.attitude_error_angle, (a, b), order=1, modes=("fwd", "rev"))
    check_grads(Q.quat_from_matrix, (jnp.asarray(QS[2].as_matrix()),), order=1, modes=("fwd", "rev"))
