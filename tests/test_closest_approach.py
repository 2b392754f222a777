"""Closest approach in continuous time (formation_jax._solve.closest_approach): the minimum separation of every
follower from the leader and between followers, against an independent inertial two-body propagation minimised by
scipy, for the three models, both adjoints, a loose tolerance, a perturbed leader, Monte Carlo (both steppings and
the keep-out count) and its gradient.

The scenario: two followers that sweep past the leader between two outputs 60 s apart (about 2 and 3 m at closest,
30 m or more at every output time), and pass each other about 5.7 m apart.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

import formation_jax as fj
from formation_jax._models.params import model_params

MU = 3.986004418e14
A, E, INC = 7000e3, 0.01, np.deg2rad(50.0)
P0 = [[2.0, -30.0, 0.5], [-1.0, 40.0, 0.0]]
V0 = [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]
DURATION = 120.0


def flyby(model="relative", rtol=1e-10, step=60.0, extra=None, **perturbations):
    pert = {"j2": False, "drag": False, **perturbations}
    return fj.scenario_from_dict({**(extra or {}),
        "orbit": {"semi_major_axis_km": A / 1e3, "eccentricity": E, "inclination_deg": 50.0},
        "followers": [{"initial": {"position_m": p, "velocity_m_s": v}} for p, v in zip(P0, V0, strict=True)],
        "perturbations": pert,
        "simulation": {"duration_s": DURATION, "output_step_s": step, "rtol": rtol, "atol": rtol, "model": model},
    })


@pytest.fixture(scope="module")
def truth():
    """Pair minima (distance, time) of an independent two-body propagation of the three spacecraft in ECI
    (scipy DOP853 at rtol 1e-13, its dense output minimised by a bounded scalar search)."""
    r_l0, v_l0 = (np.asarray(x) for x in fj.orbit.elements_to_eci(A, E, INC, 0.0, 0.0, 0.0))
    h = np.cross(r_l0, v_l0)
    e_r = r_l0 / np.linalg.norm(r_l0)
    e_h = h / np.linalg.norm(h)
    R_l_i = np.stack([e_r, np.cross(e_h, e_r), e_h], axis=1)  # LVLH -> ECI
    w = np.array([0.0, 0.0, np.linalg.norm(h) / (r_l0 @ r_l0)])
    y0 = [r_l0, v_l0]
    for p, v in zip(P0, V0, strict=True):
        p, v = np.asarray(p), np.asarray(v)
        y0 += [r_l0 + R_l_i @ p, v_l0 + R_l_i @ (v + np.cross(w, p))]

    def f(t, y):
        out = []
        for k in range(3):
            r = y[6 * k: 6 * k + 3]
            out += [y[6 * k + 3: 6 * k + 6], -MU * r / np.linalg.norm(r) ** 3]
        return np.concatenate(out)

    sol = solve_ivp(f, (0.0, DURATION), np.concatenate(y0), method="DOP853", rtol=1e-13, atol=1e-9,
                    dense_output=True)
    out = {}
    for a, b in [(1, 0), (2, 0), (1, 2)]:
        def d(t, a=a, b=b):
            y = sol.sol(t)
            return np.linalg.norm(y[6 * a: 6 * a + 3] - y[6 * b: 6 * b + 3])
        r = minimize_scalar(d, bounds=(0.0, DURATION), method="bounded", options={"xatol": 1e-10})
        out[(a, b)] = (r.fun, r.x)
    return out


@pytest.fixture(scope="module")
def traj():
    return fj.simulate(flyby())


def check(tr, truth, tol_m, tol_s):
    d = np.asarray(tr.min_separation_m)
    t = np.asarray(tr.min_separation_t_s)
    for i in range(2):
        np.testing.assert_allclose(d[i], truth[(i + 1, 0)][0], rtol=0, atol=tol_m)
        np.testing.assert_allclose(t[i], truth[(i + 1, 0)][1], rtol=0, atol=tol_s)
    dff = np.asarray(tr.min_follower_separation_m)
    np.testing.assert_allclose(dff[0, 1], truth[(1, 2)][0], rtol=0, atol=tol_m)
    np.testing.assert_allclose(dff[1, 0], dff[0, 1], rtol=0, atol=0)
    np.testing.assert_allclose(np.asarray(tr.min_follower_separation_t_s)[0, 1], truth[(1, 2)][1], rtol=0,
                               atol=tol_s)
    assert np.isinf(dff[0, 0]) and np.isinf(dff[1, 1])


def test_sweep_between_outputs_matches_the_inertial_truth(traj, truth):
    # the must-show scenario: far at every output time, within ~2-3 m in between
    grid = np.linalg.norm(np.asarray(traj.p), axis=-1)
    assert grid.min() >= 20.0
    assert truth[(1, 0)][0] < 3.5 and truth[(2, 0)][0] < 3.0
    check(traj, truth, tol_m=1e-6, tol_s=1e-3)


@pytest.mark.parametrize("model", ["relative-eci", "absolute"])
def test_every_model_reports_the_same_closest_approach(model, truth):
    check(fj.simulate(flyby(model)), truth, tol_m=1e-6, tol_s=1e-3)


def test_discrete_adjoint_and_a_loose_tolerance(truth, traj):
    tr = fj.simulate(flyby(), adjoint=fj.DiscreteAdjoint())
    np.testing.assert_allclose(tr.min_separation_m, traj.min_separation_m, rtol=0, atol=1e-12)
    # rtol 1e-6: a few long steps, the minimum still found inside them to well under 1 mm
    loose = fj.simulate(flyby(rtol=1e-6))
    assert int(loose.stats["num_accepted_steps"]) < 20
    check(loose, truth, tol_m=1e-4, tol_s=0.1)


def test_the_solution_itself_is_unchanged(traj):
    # the wrapped solver takes the same steps: states and step counts equal a solve without the tracking
    import diffrax

    from formation_jax._models.relative.dynamics import formation_vector_field, initial_state
    from formation_jax._solve.ode import output_times, solve_ode

    sc = flyby()
    prm = model_params(sc)
    sol = solve_ode(formation_vector_field, initial_state(sc, prm), (prm, None), t1=sc.simulation.duration_s,
                    saveat=diffrax.SaveAt(ts=output_times(sc)), rtol=1e-10, atol=1e-10, max_steps=4096)
    np.testing.assert_allclose(traj.p, sol.ys.p, rtol=1e-13, atol=1e-12)
    assert int(traj.stats["num_steps"]) == int(sol.stats["num_steps"])


def test_perturbed_leader_against_a_fine_grid():
    # J2 and drag on both spacecraft: the continuous minimum is below every point of a fine output grid (0.01 s)
    # and within that grid's resolution of it, (|v| dt / 2)^2 / (2 d) = 4e-6 m at 1 m/s and 3 m
    sc = flyby(j2=True, drag=True, leader=True)
    tr = fj.simulate(sc)
    fine = fj.simulate(flyby(step=0.01, j2=True, drag=True, leader=True))
    d_fine = np.linalg.norm(np.asarray(fine.p), axis=-1).min(axis=0)
    d = np.asarray(tr.min_separation_m)
    assert np.all(d <= d_fine + 1e-9)
    np.testing.assert_allclose(d, d_fine, rtol=0, atol=1e-5)


def test_monte_carlo_min_separation_and_keep_out():
    sc = flyby(extra={"montecarlo": {"samples": 4, "seed": 1, "keep_out_radius_m": 2.9,
                                     "dispersion": {"position_m": [0.05, 0.05, 0.05]}}})
    res = {"independent": fj.monte_carlo(sc, chunk=4, progress=False, stepping="independent"),
           "shared": fj.monte_carlo(sc, chunk=4, progress=False, stepping="shared", group=4)}
    for k in range(4):
        p = jnp.asarray(res["independent"].initial_position_m[k])
        tr = fj.simulate(eqx.tree_at(lambda s: s.followers.position_m, sc, p))
        np.testing.assert_allclose(res["independent"].min_separation_m[k], tr.min_separation_m, rtol=1e-9)
        # shared stepping takes another step sequence: the same minimum to the tolerance level
        np.testing.assert_allclose(res["shared"].min_separation_m[k], tr.min_separation_m, rtol=1e-7)
    # follower 1 of every sample comes within 2.9 m of the leader between outputs (none at an output time)
    assert res["independent"].keep_out_violations == 4
    assert np.all(np.asarray(res["independent"].min_separation_m)[:, 1] < 2.9)


def test_gradient_against_central_differences():
    sc = flyby()

    def closest(p0):
        s = eqx.tree_at(lambda s: s.followers.position_m, sc, sc.followers.position_m.at[0].set(p0))
        return fj.simulate(s).min_separation_m[0]

    p0 = sc.followers.position_m[0]
    g = jax.grad(closest)(p0)
    h = 1e-4
    fd = np.array([(closest(p0.at[i].add(h)) - closest(p0.at[i].add(-h))) / (2 * h) for i in range(3)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7)
    assert np.linalg.norm(g) > 0.1  # a closest approach moves with the initial position
