"""Closest approach in continuous time (formation_jax._solve.closest_approach): the minimum separation of every
follower from the leader and between followers, against an independent inertial two-body propagation minimised by
scipy, for the three models, both adjoints, a loose tolerance, a perturbed leader, Monte Carlo (both steppings and
the keep-out count) and its gradient; and the screened follower pairs of a swarm against a brute force on a fine
output grid, a near miss inside a step, and the all-pairs search (``screen=False``) where the screening's buffer
overflows.

The scenario: two followers that sweep past the leader between two outputs 60 s apart (about 2 and 3 m at closest,
30 m or more at every output time), and pass each other about 5.7 m apart.
"""

import tomllib
from importlib.resources import files

import diffrax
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


def flyby(model="relative", rtol=1e-10, step=60.0, extra=None, p0=P0, v0=V0, duration=DURATION, **perturbations):
    pert = {"j2": False, "drag": False, **perturbations}
    return fj.scenario_from_dict({**(extra or {}),
        "orbit": {"semi_major_axis_km": A / 1e3, "eccentricity": E, "inclination_deg": 50.0},
        "followers": [{"initial": {"position_m": p, "velocity_m_s": v}} for p, v in zip(p0, v0, strict=True)],
        "perturbations": pert,
        "simulation": {"duration_s": duration, "output_step_s": step, "rtol": rtol, "atol": rtol, "model": model},
    })


def two_body_minima(p0=P0, v0=V0, duration=DURATION, pairs=((1, 0), (2, 0), (1, 2))):
    """Pair minima (distance, time) of an independent two-body propagation of the leader (0) and the followers
    (1, 2, ...) in ECI (scipy DOP853 at rtol 1e-13, its dense output minimised by a bounded scalar search)."""
    r_l0, v_l0 = (np.asarray(x) for x in fj.orbit.elements_to_eci(A, E, INC, 0.0, 0.0, 0.0))
    h = np.cross(r_l0, v_l0)
    e_r = r_l0 / np.linalg.norm(r_l0)
    e_h = h / np.linalg.norm(h)
    R_l_i = np.stack([e_r, np.cross(e_h, e_r), e_h], axis=1)  # LVLH -> ECI
    w = np.array([0.0, 0.0, np.linalg.norm(h) / (r_l0 @ r_l0)])
    y0 = [r_l0, v_l0]
    for p, v in zip(p0, v0, strict=True):
        p, v = np.asarray(p), np.asarray(v)
        y0 += [r_l0 + R_l_i @ p, v_l0 + R_l_i @ (v + np.cross(w, p))]

    def f(t, y):
        out = []
        for k in range(1 + len(p0)):
            r = y[6 * k: 6 * k + 3]
            out += [y[6 * k + 3: 6 * k + 6], -MU * r / np.linalg.norm(r) ** 3]
        return np.concatenate(out)

    sol = solve_ivp(f, (0.0, duration), np.concatenate(y0), method="DOP853", rtol=1e-13, atol=1e-9,
                    dense_output=True)
    out = {}
    for a, b in pairs:
        def d(t, a=a, b=b):
            y = sol.sol(t)
            return np.linalg.norm(y[6 * a: 6 * a + 3] - y[6 * b: 6 * b + 3])
        r = minimize_scalar(d, bounds=(0.0, duration), method="bounded", options={"xatol": 1e-10})
        out[(a, b)] = (r.fun, r.x)
    return out


@pytest.fixture(scope="module")
def truth():
    return two_body_minima()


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


# ---- the screened follower pairs (closest_approach's module docstring)


def swarm(n, seed=0, box_m=300.0, speed_m_s=0.3, duration=600.0, step=0.5):
    """The seed scenario (J2 and drag on the followers) with n followers at uniform random positions within
    ``box_m`` of the leader per axis and normal random velocities, over ``duration`` with outputs every ``step``."""
    data = tomllib.loads(files("formation_jax").joinpath("data/seed_scenario.toml").read_text())
    rng = np.random.default_rng(seed)
    data["followers"] = [{"initial": {"position_m": list(p), "velocity_m_s": list(v)}}
                         for p, v in zip(rng.uniform(-box_m, box_m, (n, 3)), rng.normal(0.0, speed_m_s, (n, 3)),
                                         strict=True)]
    data["simulation"].update(duration_s=duration, output_step_s=step)
    return fj.scenario_from_dict(data)


def grid_minima(p):
    r"""Every follower pair's smallest distance over the output grid (T, n, 3) -> (n, n), and how far above its
    continuous minimum it can lie: a quarter of the grid's second difference there (twice the parabola's
    $d''\,(\Delta t / 2)^2 / 2$), zero where it is at the grid's first or last point (an exact state)."""
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
    k = np.argmin(d, axis=0)
    inner = (k > 0) & (k < d.shape[0] - 1)
    kk = np.clip(k, 1, d.shape[0] - 2)
    take = lambda j: np.take_along_axis(d, j[None], axis=0)[0]  # noqa: E731
    curvature = take(kk - 1) - 2 * take(kk) + take(kk + 1)
    return d.min(axis=0), np.where(inner, curvature / 4, 0.0)


def test_swarm_minima_against_a_brute_force_grid():
    # 32 followers, 600 s from perigee: every pair's continuous minimum is at or below its minimum over a 0.5 s output
    # grid, and above it by no more than that grid's resolution allows
    sc = swarm(32)
    tr = fj.simulate(sc)
    p = np.asarray(tr.p)
    grid, resolution = grid_minima(p)
    d = np.asarray(tr.min_follower_separation_m)
    off = ~np.eye(32, dtype=bool)
    gap = grid[off] - d[off]
    assert np.all(gap >= -1e-9)
    assert np.all(gap <= resolution[off] + 1e-6)
    k = np.argmin(d[off])  # the closest pair: within 1 mm of the grid's minimum
    assert gap[k] <= 1e-3 and d[off][k] < 100.0
    # the reported instant lies within the grid interval around the grid's own minimum
    step = float(sc.simulation.output_step_s)
    i, j = np.argwhere(off & (d == d[off][k]))[0]
    t_grid = float(tr.t[np.argmin(np.linalg.norm(p[:, i] - p[:, j], axis=-1))])
    assert abs(float(tr.min_follower_separation_t_s[i, j]) - t_grid) <= step


def near_miss(distance_m=2e-3, t_c=40.0, dv=(0.0, 1.0, 0.2)):
    """Two followers whose two-body motions pass ``distance_m`` apart at ``t_c`` (about 10 m from the leader), their
    LVLH states at t = 0: the ECI states at ``t_c`` propagated back (scipy DOP853)."""
    r_l0, v_l0 = (np.asarray(x) for x in fj.orbit.elements_to_eci(A, E, INC, 0.0, 0.0, 0.0))

    def two_body(y, t):
        def f(_, y):
            return np.concatenate([y[3:], -MU * y[:3] / np.linalg.norm(y[:3]) ** 3])
        return solve_ivp(f, (0.0, t), y, method="DOP853", rtol=1e-13, atol=1e-9).y[:, -1]

    leader_c = two_body(np.concatenate([r_l0, v_l0]), t_c)
    dv = np.asarray(dv)
    off = np.cross(dv, leader_c[:3])
    off = distance_m * off / np.linalg.norm(off)  # perpendicular to the relative velocity
    base = leader_c + np.concatenate([[0.0, 0.0, 10.0], [0.0, 0.0, 0.0]])
    h = np.cross(r_l0, v_l0)
    e_r, e_h = r_l0 / np.linalg.norm(r_l0), h / np.linalg.norm(h)
    R_l_i = np.stack([e_r, np.cross(e_h, e_r), e_h], axis=1)
    w = np.array([0.0, 0.0, np.linalg.norm(h) / (r_l0 @ r_l0)])
    p0, v0 = [], []
    for y_c in (base + np.concatenate([0.5 * off, 0.5 * dv]), base - np.concatenate([0.5 * off, 0.5 * dv])):
        y = two_body(y_c, -t_c)
        p = R_l_i.T @ (y[:3] - r_l0)
        p0.append(p.tolist())
        v0.append((R_l_i.T @ (y[3:] - v_l0) - np.cross(w, p)).tolist())
    return p0, v0


def test_near_miss_inside_a_step():
    # two followers 2 mm apart for an instant 40 s in, tens of metres apart at the outputs (0, 60, 120 s): the screened
    # search finds the pass inside its step, to the two-body truth's accuracy
    p0, v0 = near_miss()
    ref = two_body_minima(p0, v0, pairs=((1, 2),))[(1, 2)]
    assert ref[0] < 2.5e-3 and abs(ref[1] - 40.0) < 0.1
    tr = fj.simulate(flyby(p0=p0, v0=v0))
    grid = np.linalg.norm(np.asarray(tr.p)[:, 0] - np.asarray(tr.p)[:, 1], axis=-1)
    assert grid.min() > 20.0
    np.testing.assert_allclose(float(tr.min_follower_separation_m[0, 1]), ref[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(float(tr.min_follower_separation_t_s[0, 1]), ref[1], rtol=0, atol=1e-3)
    assert int(tr.stats["num_accepted_steps"]) > 3  # the pass is inside a step, not at its end


@eqx.filter_jit
def all_pairs_search(sc):
    """The follower pairs' minima (n, n) and instants of the all-pairs search (``screen=False``), and the states at
    every accepted step's end."""
    from formation_jax._models.relative.dynamics import formation_vector_field, initial_state
    from formation_jax._solve.closest_approach import of_solution, separation_matrices, wrap
    from formation_jax._solve.ode import solve_ode

    prm = model_params(sc)
    n = sc.followers.count
    sol = solve_ode(formation_vector_field, initial_state(sc, prm), (prm, None), t1=sc.simulation.duration_s,
                    saveat=diffrax.SaveAt(t0=True, steps=True, solver_state=True), rtol=sc.simulation.rtol,
                    atol=sc.simulation.atol, max_steps=512, solver=wrap(None, lambda y: (y.p, y.v), n, screen=False))
    _, _, d_ff, t_ff = separation_matrices(of_solution(sol), n)
    return d_ff, t_ff, sol.ys.p, sol.ys.v


def test_buffer_overflow_equals_the_all_pairs_search():
    # 24 followers on a ring 40 m around a point 20 m from the leader, all moving to it at 1 m/s: hundreds of pairs
    # turn within a few steps, more than the screened search's buffer holds (and many in one chunk), so its further
    # batches and rounds run; the minima and instants equal the all-pairs search's to rounding
    from formation_jax._solve.closest_approach import _layout

    n = 24
    rng = np.random.default_rng(3)
    ang = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.zeros(n), 40.0 * np.cos(ang), 40.0 * np.sin(ang)], axis=1) + rng.normal(0.0, 0.5, (n, 3))
    p0 = (ring + [20.0, 0.0, 0.0]).tolist()
    v0 = (-ring / 40.0).tolist()
    sc = flyby(p0=p0, v0=v0, duration=80.0, step=40.0)
    tr = fj.simulate(sc)
    d_all, t_all, p, v = (np.asarray(x) for x in all_pairs_search(sc))
    keep = np.isfinite(p[:, 0, 0])  # the saved steps (the buffer's rows past the last are inf)
    dp = p[keep][:, :, None] - p[keep][:, None]
    g = np.sum(dp * (v[keep][:, :, None] - v[keep][:, None]), axis=-1)
    turns = np.sum(np.triu((g[:-1] < 0) & (g[1:] >= 0), 1), axis=(1, 2))
    assert turns.max() > _layout(n).M
    off = ~np.eye(n, dtype=bool)
    d = np.asarray(tr.min_follower_separation_m)
    np.testing.assert_allclose(d[off], d_all[off], rtol=1e-12, atol=0)
    # the instant of a flat minimum: the same to about sqrt(eps) of the step (which iterate rounds lowest)
    np.testing.assert_allclose(np.asarray(tr.min_follower_separation_t_s)[off], t_all[off], rtol=0, atol=1e-4)
    assert d[off].min() < 1.0
