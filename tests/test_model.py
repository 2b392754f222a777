"""The 6DOF model: structure (skew-symmetry, SPD inertia) and the fused vector field against the
seed's matrix form, eqs. (19), (28), (30)-(31)."""

import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

import formation_jax as fj
from formation_jax._models.params import model_params
from formation_jax._models.relative import rotation as _rotation
from formation_jax._models.relative import translation as _translation
from formation_jax._models.relative.dynamics import (
    FormationState,
    formation_vector_field,
    leader_kinematics,
)

RNG = np.random.default_rng(42)
MU = 3.986004418e14


def random_inertia(rng):
    R = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    a, b = rng.uniform(0.02, 0.1, size=2)
    c = rng.uniform(abs(a - b) + 1e-3, a + b - 1e-3)
    return jnp.asarray(R @ np.diag([a, b, c]) @ R.T)


def random_quat(rng):
    x = Rotation.random(random_state=rng.integers(1 << 30)).as_quat()
    return jnp.asarray([x[3], x[0], x[1], x[2]])


@pytest.mark.parametrize("seed", range(5))
def test_structure(seed):
    rng = np.random.default_rng(seed)
    J = random_inertia(rng)
    m = float(rng.uniform(10, 200))
    nud = float(rng.uniform(1e-4, 2e-3))
    w, wl = (jnp.asarray(rng.normal(size=3) * 0.1) for _ in range(2))
    Ct = fj.C_t(nud, m)
    Cr = fj.C_r(w, wl, J)
    C = fj.C_6dof(nud, m, w, wl, J)
    for A in (Ct, Cr, C):
        np.testing.assert_allclose(A, -A.T, atol=1e-15)
    M = fj.M_f(m, J)
    np.testing.assert_allclose(M, M.T, atol=0)
    assert np.all(np.linalg.eigvalsh(np.asarray(M)) > 0)
    # x^T C x = 0: C does no work
    x = jnp.asarray(rng.normal(size=6))
    assert abs(float(x @ C @ x)) < 1e-14
    # Lambda: T^T T = I/4 block, so Lambda^T Lambda = diag(I, I/4)
    L = fj.Lambda(random_quat(rng))
    np.testing.assert_allclose(L.T @ L, np.diag([1, 1, 1, 0.25, 0.25, 0.25]), atol=1e-15)


def test_n_r_general_form_equals_seed_eq29_for_free_leader():
    rng = RNG
    J_f, J_l = random_inertia(rng), random_inertia(rng)
    q = random_quat(rng)
    w_l = jnp.asarray(rng.normal(size=3) * 0.1)
    wl_fb = fj.quaternion.quat_rotate_inverse(q, w_l)
    wdot_l = _rotation.leader_angular_acceleration_free(w_l, J_l, jnp.linalg.inv(J_l))
    wdot_fb = fj.quaternion.quat_rotate_inverse(q, wdot_l)
    np.testing.assert_allclose(fj.n_r(wl_fb, wdot_fb, J_f), _rotation.n_r_free_leader(q, w_l, J_f, J_l),
                               rtol=1e-12, atol=1e-18)


def test_n_t_seed_form():
    r_l, p, m = 6.9e6, jnp.asarray([30.0, -20.0, 5.0]), 50.0
    r_f = float(_translation.follower_radius(r_l, p))
    naive = m * MU * (r_l / r_f**3 - 1 / r_l**2)
    np.testing.assert_allclose(fj.n_t(r_l, p, m)[0], naive, rtol=1e-7)  # naive loses digits
    # D_t p + n_t is the gravity difference -m mu (r_f/r_f^3 - r_l/r_l^3) plus frame terms
    nud, nudd = 1.1e-3, 2e-7
    lhs = fj.D_t(nud, nudd, r_f, m) @ p + fj.n_t(r_l, p, m)
    rf_vec = np.array([r_l, 0, 0]) + np.asarray(p)
    grav = -m * MU * (rf_vec / r_f**3 - np.array([1 / r_l**2, 0, 0]))
    frame = m * np.array([-nud**2 * p[0] - nudd * p[1], -nud**2 * p[1] + nudd * p[0], 0.0])
    np.testing.assert_allclose(lhs, -grav + frame, rtol=1e-6, atol=1e-12)


def _random_state_and_params(rng, mode, n=3):
    sc = fj.load_scenario()
    import dataclasses

    J_f = jnp.stack([random_inertia(rng) for _ in range(n)])
    foll = sc.followers
    foll = dataclasses.replace(
        foll,
        mass_kg=jnp.asarray(rng.uniform(10, 200, n)), inertia_kg_m2=J_f,
        drag_area_m2=jnp.asarray(rng.uniform(0.1, 2, n)),
        constant_force_lvlh_N=jnp.asarray(rng.normal(size=(n, 3)) * 1e-3),
        constant_torque_body_Nm=jnp.asarray(rng.normal(size=(n, 3)) * 1e-5),
        position_m=jnp.zeros((n, 3)), velocity_m_s=jnp.zeros((n, 3)), attitude=jnp.zeros((n, 4)),
        angular_velocity_rad_s=jnp.zeros((n, 3)))
    leader = dataclasses.replace(sc.leader, inertia_kg_m2=random_inertia(rng), attitude_mode=mode)
    pert = dataclasses.replace(sc.perturbations, gravity_gradient=True)
    sc = dataclasses.replace(sc, followers=foll, leader=leader, perturbations=pert)
    prm = model_params(sc)
    y = FormationState(
        nu=jnp.asarray(1.3), q_l=random_quat(rng), w_l=jnp.asarray(rng.normal(size=3) * 0.05),
        p=jnp.asarray(rng.normal(size=(n, 3)) * 100), v=jnp.asarray(rng.normal(size=(n, 3)) * 0.1),
        q=jnp.stack([random_quat(rng) for _ in range(n)]), w=jnp.asarray(rng.normal(size=(n, 3)) * 0.1))
    return y, prm


@pytest.mark.parametrize("mode", ["free", "lvlh"])
def test_fused_vector_field_equals_seed_matrix_form(mode):
    from formation_jax._models.relative.dynamics import follower_perturbation_acceleration
    from formation_jax._perturbations import gravity_gradient_torque

    y, prm = _random_state_and_params(np.random.default_rng(7), mode)
    dy = formation_vector_field(0.0, y, (prm, None))
    lk = leader_kinematics(y, prm)
    Q = fj.quaternion
    for k in range(y.p.shape[0]):
        q = y.q[k]
        wl_fb = Q.quat_rotate_inverse(q, lk.w_l)
        wdot_fb = Q.quat_rotate_inverse(q, lk.w_l_dot)
        F_d = prm.m_f[k] * follower_perturbation_acceleration(y.p[k], y.v[k], lk, prm.ballistic[k], prm)
        r_fb = Q.quat_rotate_inverse(q, Q.quat_rotate_inverse(y.q_l, y.p[k] + jnp.asarray([lk.r_l, 0, 0])))
        tau_d = gravity_gradient_torque(r_fb, prm.J_f[k])
        U = jnp.concatenate([prm.force_lvlh[k], prm.torque_fb[k]])
        W = jnp.concatenate([F_d, tau_d])
        x1 = jnp.concatenate([y.p[k], q])
        x2 = jnp.concatenate([y.v[k], y.w[k]])
        x1d, x2d = fj.model_6dof(x1, x2, r_l=lk.r_l, nu_dot=lk.nu_dot, nu_ddot=lk.nu_ddot, m_f=prm.m_f[k],
                                 J_f=prm.J_f[k], w_i_lb_fb=wl_fb, wdot_i_lb_fb=wdot_fb, U=U, W=W)
        np.testing.assert_allclose(dy.p[k], x1d[:3], rtol=1e-14)
        np.testing.assert_allclose(dy.q[k], x1d[3:], rtol=1e-12, atol=1e-16)
        np.testing.assert_allclose(dy.v[k], x2d[:3], rtol=1e-7, atol=1e-14)
        np.testing.assert_allclose(dy.w[k], x2d[3:], rtol=1e-10, atol=1e-16)


def test_leader_kinematics_modes():
    y, prm = _random_state_and_params(np.random.default_rng(3), "lvlh")
    lk = leader_kinematics(y, prm)
    # lvlh: omega^{lb}_{i,lb} = R^{lb}_l nu_dot e_h and the attitude is held
    np.testing.assert_allclose(lk.w_l, fj.quaternion.quat_rotate_inverse(y.q_l, jnp.asarray([0, 0, lk.nu_dot])),
                               rtol=1e-14)
    assert float(jnp.max(jnp.abs(lk.q_l_dot))) == 0.0


def test_model_grads():
    rng = np.random.default_rng(11)
    J = random_inertia(rng)
    w, wl = (jnp.asarray(rng.normal(size=3) * 0.1) for _ in range(2))
    check_grads(lambda w, wl, J: fj.C_r(w, wl, J) @ w, (w, wl, J), order=1, modes=("fwd", "rev"))
    check_grads(lambda p, rl: fj.n_t(rl, p, 50.0), (jnp.asarray([10.0, -20.0, 3.0]), 6.9e6), order=1,
                modes=("fwd", "rev"), rtol=1e-5)
    check_grads(lambda p, v, nud: _translation.relative_acceleration(p, v, 6.9e6, nud, 1e-7, jnp.zeros(3)),
                (jnp.asarray([10.0, -20.0, 3.0]), jnp.asarray([0.1, 0.0, -0.2]), 1.1e-3), order=1,
                modes=("fwd", "rev"), rtol=1e-5)
    y, prm = _random_state_and_params(rng, "free", n=1)

    def f(p, w, q_l):
        yy = FormationState(nu=y.nu, q_l=q_l, w_l=y.w_l, p=p, v=y.v, q=y.q, w=w)
        out = formation_vector_field(0.0, yy, (prm, None))
        return jnp.concatenate([out.v.ravel() * 1e3, out.w.ravel()])

    check_grads(f, (y.p, y.w, y.q_l), order=1, modes=("fwd", "rev"), rtol=1e-5)
