"""fj.state_transition_matrix: the STM of the nonlinear model by forward-mode AD through the solve, against the
Yamanaka-Ankersen STM (Keplerian leader, 1 mm separation, eccentric orbit), against central differences of
fj.simulate with both spacecraft perturbed, across the three models, and Liouville's det = 1."""

import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj

MU = 3.986004418e14


def scenario(followers, a_km=9000.0, e=0.2, duration=None, model="relative", **perturbations):
    a = a_km * 1e3
    half = np.pi * np.sqrt(a**3 / MU)
    return fj.scenario_from_dict({
        "orbit": {"semi_major_axis_km": a_km, "eccentricity": e, "inclination_deg": 35.0, "true_anomaly_deg": 40.0},
        "followers": [{"initial": {"position_m": p, "velocity_m_s": v}} for p, v in followers],
        "perturbations": {"j2": False, "drag": False, **perturbations},
        "simulation": {"duration_s": half if duration is None else duration, "output_step_s": 600.0,
                       "rtol": 1e-12, "atol": 1e-12, "model": model},
    })


def rel_frobenius(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(np.asarray(b)))


def test_equals_yamanaka_ankersen_for_a_close_follower():
    # the must-show: Keplerian leader, no perturbations, 1 mm from the leader, e = 0.2, half a period
    sc = scenario([([1e-3, 0.0, 0.0], [0.0, 0.0, 0.0]), ([0.0, -1e-3, 0.0], [0.0, 0.0, 1e-6])])
    phi = fj.state_transition_matrix(sc)
    ya = fj.linear.yamanaka_ankersen(sc)
    assert phi.shape == (2, 6, 6)
    for f in range(2):
        assert rel_frobenius(phi[f], ya) < 1e-6
    # and it is not the identity or Clohessy-Wiltshire: the comparison can fail
    assert rel_frobenius(fj.linear.clohessy_wiltshire(sc), ya) > 1e-2


def test_far_follower_departs_from_the_linear_stm():
    # 10 km away the nonlinear STM differs from YA by far more than the 1 mm case: the linearisation breaks
    near = fj.state_transition_matrix(scenario([([1e-3, 0.0, 0.0], [0.0, 0.0, 0.0])]))
    far = fj.state_transition_matrix(scenario([([1e4, 0.0, 0.0], [0.0, 0.0, 0.0])]))
    ya = fj.linear.yamanaka_ankersen(scenario([([1e-3, 0.0, 0.0], [0.0, 0.0, 0.0])]))
    assert rel_frobenius(far[0], ya) > 1e3 * rel_frobenius(near[0], ya)


@pytest.fixture(scope="module")
def perturbed():
    return scenario([([50.0, -200.0, 30.0], [0.05, 0.0, -0.02]), ([-20.0, 100.0, 0.0], [0.0, 0.1, 0.0])],
                    a_km=6878.0, e=0.01, duration=1800.0, j2=True, drag=True, leader=True)


def test_perturbed_against_central_differences(perturbed):
    sc = perturbed
    phi = np.asarray(fj.state_transition_matrix(sc))
    import dataclasses

    import equinox as eqx

    sim = dataclasses.replace(sc.simulation, output_step_s=sc.simulation.duration_s, num_outputs=2)
    base = eqx.tree_at(lambda s: s.simulation, sc, sim)
    x0 = np.concatenate([np.asarray(sc.followers.position_m), np.asarray(sc.followers.velocity_m_s)], axis=-1)

    def final(x):
        s = eqx.tree_at(lambda s: (s.followers.position_m, s.followers.velocity_m_s), base,
                        (jnp.asarray(x[:, :3]), jnp.asarray(x[:, 3:])))
        tr = fj.simulate(s)
        return np.concatenate([np.asarray(tr.p[-1]), np.asarray(tr.v[-1])], axis=-1)

    steps = np.array([1e-1, 1e-1, 1e-1, 1e-4, 1e-4, 1e-4])
    fd = np.zeros_like(phi)
    for j in range(6):  # perturb column j of every follower at once (the followers do not interact)
        dx = np.zeros_like(x0)
        dx[:, j] = steps[j]
        fd[:, :, j] = (final(x0 + dx) - final(x0 - dx)) / (2 * steps[j])
    for f in range(2):
        assert rel_frobenius(phi[f], fd[f]) < 1e-5
    # the perturbations matter at this level: the STM of the Keplerian problem differs
    kep = np.asarray(fj.state_transition_matrix(scenario(
        [([50.0, -200.0, 30.0], [0.05, 0.0, -0.02]), ([-20.0, 100.0, 0.0], [0.0, 0.1, 0.0])], a_km=6878.0, e=0.01,
        duration=1800.0)))
    assert rel_frobenius(kep[0], phi[0]) > 1e-4


@pytest.mark.parametrize("model", ["relative-eci", "absolute"])
def test_every_model_gives_the_same_stm(perturbed, model):
    import equinox as eqx

    ref = fj.state_transition_matrix(perturbed)
    other = fj.state_transition_matrix(eqx.tree_at(lambda s: s.simulation, perturbed,
                                                   __import__("dataclasses").replace(perturbed.simulation,
                                                                                     model=model)))
    assert rel_frobenius(other, ref) < 1e-6


def test_liouville_determinant_is_one_without_drag():
    # the relative motion without drag is divergence-free in (p, v) (the velocity terms are skew), so det = 1
    phi = fj.state_transition_matrix(scenario([([300.0, -500.0, 100.0], [0.1, 0.0, 0.05])], j2=True))
    np.testing.assert_allclose(np.linalg.det(np.asarray(phi[0])), 1.0, rtol=0, atol=1e-8)


def test_twelve_by_twelve_with_the_attitude():
    # translation and rotation: with gravity gradient on, the attitude blocks are the finite differences of the
    # attitude error and rate; without any coupling term the translation does not depend on the attitude
    import equinox as eqx

    from formation_jax._solve.stm import _attitude_error, _perturbed_attitude

    base = scenario([([30.0, -50.0, 10.0], [0.01, 0.0, -0.02])], a_km=6878.0, e=0.05, duration=600.0,
                    gravity_gradient=True)
    base = eqx.tree_at(lambda s: (s.followers.attitude, s.followers.angular_velocity_rad_s), base,
                       (jnp.array([[0.9, 0.1, -0.3, 0.2]]) / jnp.linalg.norm(jnp.array([0.9, 0.1, -0.3, 0.2])),
                        jnp.array([[0.01, -0.02, 0.005]])))
    phi = np.asarray(fj.state_transition_matrix(base, attitude=True))[0]
    assert phi.shape == (12, 12)
    np.testing.assert_allclose(phi[:6, :6], np.asarray(fj.state_transition_matrix(base))[0], rtol=1e-10,
                               atol=1e-12)
    # the rotation does not move the centre of mass: no rotation -> translation coupling
    np.testing.assert_allclose(phi[:6, 6:], 0.0, atol=1e-12)
    import dataclasses

    sim = dataclasses.replace(base.simulation, output_step_s=base.simulation.duration_s, num_outputs=2)
    b2 = eqx.tree_at(lambda s: s.simulation, base, sim)
    nominal = fj.simulate(b2)

    def att_out(dtheta, dw):
        s = eqx.tree_at(lambda s: (s.followers.attitude, s.followers.angular_velocity_rad_s), b2,
                        (_perturbed_attitude(b2.followers.attitude, dtheta[None]),
                         b2.followers.angular_velocity_rad_s + dw[None]))
        tr = fj.simulate(s)
        return np.concatenate([np.asarray(_attitude_error(nominal.q[-1], tr.q[-1]))[0], np.asarray(tr.w[-1, 0])])

    steps = [1e-5] * 3 + [1e-7] * 3  # rad, rad/s (a rate error grows into an angle over the 600 s)
    fd = np.zeros((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = steps[j]
        plus = att_out(jnp.asarray(d[:3]), jnp.asarray(d[3:]))
        minus = att_out(jnp.asarray(-d[:3]), jnp.asarray(-d[3:]))
        fd[:, j] = (plus - minus) / (2 * steps[j])
    assert rel_frobenius(phi[6:, 6:], fd) < 1e-6
    assert rel_frobenius(phi[6:, 6:], np.eye(6)) > 1e-2  # 600 s of tumbling: far from the identity
