"""The arbiter: the relative model against an independent inertial propagation of both spacecraft.

For circular, e = 0.2 and e = 0.7 orbits, both leader attitude modes, tumbling bodies with unequal
(non-diagonal) inertias, J2 and drag, and the open-loop constant force / torque inputs, the relative
trajectory from ``simulate`` must match the reference (``inertial_reference.py``: scipy DOP853 in ECI,
Encke-style follower offset, Euler's equations for both attitudes) within the bounds of the core issue:
position 1e-8 max|p| + 1 mm, velocity 1e-8 max|v| + 1e-6 m/s, attitude angle 1e-4 rad, angular velocity
1e-5 max|w| + 1e-7 rad/s.
"""

import numpy as np
import pytest
from helpers import assert_within_bounds
from inertial_reference import propagate
from truth_cases import CASES, case, reference_input

import formation_jax as fj


@pytest.mark.parametrize("name,data", CASES, ids=[c[0] for c in CASES])
def test_relative_model_matches_inertial_truth(name, data):
    traj = fj.simulate(fj.scenario_from_dict(data, name))
    ts = np.asarray(traj.t)
    assert ts[-1] == data["simulation"]["duration_s"]
    # the motion is large enough that a wrong term would show: J2 drives km-level relative drift
    assert np.max(np.abs(np.asarray(traj.p))) > 1e3
    for k, ref in enumerate(propagate(reference_input(data), ts)):
        assert_within_bounds(traj, ref, k, f"{name} follower {k}")


def test_truth_with_gravity_gradient_and_no_drag():
    name, data = case("circular-gg", e=0.01, perigee_km=500.0, duration=900.0)
    data["perturbations"] = {"j2": True, "drag": False, "gravity_gradient": True}
    traj = fj.simulate(fj.scenario_from_dict(data, name))
    refs = propagate(reference_input(data), np.asarray(traj.t), drag=False, gravity_gradient=True)
    for k, ref in enumerate(refs):
        assert_within_bounds(traj, ref, k, name)
    # and the gravity-gradient torque is large enough to matter at this tolerance
    ref_no_gg = propagate(reference_input(data), np.asarray(traj.t), drag=False, gravity_gradient=False)[0]
    assert np.max(np.linalg.norm(ref_no_gg["w"] - np.asarray(traj.w)[:, 0], axis=-1)) > 1e-6


def test_the_reference_can_tell_a_wrong_model():
    """Guard: the comparison fails for a modified scenario (drag coefficient 10% off)."""
    name, data = CASES[1]
    traj = fj.simulate(fj.scenario_from_dict(data, name))
    ts = np.asarray(traj.t)
    ref = propagate(reference_input(data), ts, cd=2.2 * 1.1)[0]
    with pytest.raises(AssertionError):
        assert_within_bounds(traj, ref, 0, "perturbed")
