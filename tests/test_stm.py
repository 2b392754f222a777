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
