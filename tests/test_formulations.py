"""The three formulations agree: ``model = "absolute"`` (seed 000 eq. 64 in each form 1 to 4, with and without an
offset reference point) and ``model = "relative-eci"`` (seed 002 Sec. 3.4) against ``model = "relative"`` and
against the independent inertial truth (``inertial_reference.py``), within the core issue's bounds; gradients of
the new vector fields; the scenario keys and their errors; the command with ``model = "absolute"``.

Each model configuration is a separate compilation (several seconds), so the cases are short (600 s) and few.
"""

import copy

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_within_bounds
from inertial_reference import attitude_angle, propagate
from jax.flatten_util import ravel_pytree
from jax.test_util import check_grads
from truth_cases import CASES, case, reference_input

import formation_jax as fj
from formation_jax._cli.main import main
from formation_jax._io.toml_writer import dumps
from formation_jax._models.absolute import engine as _absolute
from formation_jax._models.params import absolute_params, model_params
from formation_jax._models.relative_eci import engine as _relative_eci

OFFSET_LEADER = [0.3, -0.2, 0.5]
OFFSET_FOLLOWERS = [[-0.4, 0.1, 0.25], [0.2, 0.35, -0.15]]

# (model, form, offset). Forms 3 and 4 about o = c are forms 1 and 2 term by term (M_o = M_c and
# C_3^ss = C_1^ss, C_4^ss = C_2^ss at r = 0; tests/test_rigid_body.py), so without an offset they are run as
# forms 1 and 2, and with one as themselves; forms 1 and 2 ignore the point (test_defaults_and_reference_points).
FREE_CONFIGS = [("relative-eci", None, False), ("absolute", 1, False), ("absolute", 2, False),
                ("absolute", 3, True), ("absolute", 4, True)]
LVLH_CONFIGS = [("relative-eci", None, False), ("absolute", 3, True)]


def configure(data, model, form, offset):
    d = copy.deepcopy(data)
    d["simulation"]["model"] = model
    if form is not None:
        d["simulation"]["form"] = form
    if offset:
        d["leader"]["reference_point_body_m"] = OFFSET_LEADER
        for f, r in zip(d["followers"], OFFSET_FOLLOWERS, strict=True):
            f["reference_point_body_m"] = r
    return d


def label(model, form, offset):
    return model + ("" if form is None else f"-form{form}") + ("-offset" if offset else "")


def short(data, duration=600.0, step=120.0):
    d = copy.deepcopy(data)
    d["simulation"].update(duration_s=duration, output_step_s=step)
    return d


# Case A: e = 0.2, free tumbling leader, two tumbling followers, J2, drag, constant force and torque inputs.
FREE = short(dict(CASES)["e0.2-free-tumbling"])
# Case B: e = 0.7, leader held in LVLH, gravity-gradient torque on the followers as well.
_, _LVLH = case("e0.7-lvlh-gg", e=0.7, perigee_km=300.0, mode="lvlh", nu=-60.0)
_LVLH["perturbations"]["gravity_gradient"] = True
LVLH = short(_LVLH)
CASE_DATA = {"free": (FREE, {}), "lvlh": (LVLH, {"gravity_gradient": True})}
NO_PROGRESS = diffrax.NoProgressMeter()  # as the command passes it: its compilation is then shared


@pytest.fixture(scope="module")
def runs():
    """Per case: the relative model's trajectory and the inertial truth at its output times."""
    out = {}
    for key, (data, flags) in CASE_DATA.items():
        rel = fj.simulate(fj.scenario_from_dict(data, key))
        out[key] = (rel, propagate(reference_input(data), np.asarray(rel.t), **flags))
    return out


def _check(key, runs, model, form, offset):
    data, _ = CASE_DATA[key]
    rel, refs = runs[key]
    traj = fj.simulate(fj.scenario_from_dict(configure(data, model, form, offset), key), progress_meter=NO_PROGRESS)
    name = f"{key} {label(model, form, offset)}"
    assert int(traj.result) == 0
    np.testing.assert_array_equal(np.asarray(traj.t), np.asarray(rel.t))
    for k, ref in enumerate(refs):
        assert_within_bounds(traj, ref, k, f"{name} follower {k}")  # against the inertial truth
        # and against the relative model, same bounds (the two errors add)
        rel_k = {a: np.asarray(getattr(rel, a))[:, k] for a in ("p", "v", "q", "w")}
        assert_within_bounds(traj, rel_k, k, f"{name} follower {k} vs relative")
    np.testing.assert_allclose(np.asarray(traj.nu), np.asarray(rel.nu), rtol=0, atol=1e-9)
    assert np.max(attitude_angle(np.asarray(traj.q_l), np.asarray(rel.q_l))) < 1e-6
    np.testing.assert_allclose(np.asarray(traj.w_l), np.asarray(rel.w_l), rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(traj.q_norm), 1.0, atol=1e-9)
    return traj


@pytest.mark.parametrize("config", FREE_CONFIGS, ids=[label(*c) for c in FREE_CONFIGS])
def test_free_leader_matches_relative_and_truth(config, runs):
    _check("free", runs, *config)


@pytest.mark.parametrize("config", LVLH_CONFIGS, ids=[label(*c) for c in LVLH_CONFIGS])
def test_lvlh_leader_with_gravity_gradient_matches_relative_and_truth(config, runs):
    _check("lvlh", runs, *config)


def test_the_comparison_can_tell_a_wrong_model(runs):
    """Guard: the bounds fail for the truth of a perturbed scenario (follower 0 mass 10 % off, which changes its
    drag and its input accelerations)."""
    data, _ = CASE_DATA["free"]
    rel, _ = runs["free"]
    wrong = copy.deepcopy(data)
    wrong["followers"][0]["mass_kg"] *= 1.1
    ref = propagate(reference_input(wrong), np.asarray(rel.t))[0]
    with pytest.raises(AssertionError):
        assert_within_bounds(rel, ref, 0, "perturbed")


# ---- the command


def test_command_simulate_with_absolute_form_4(tmp_path, runs):
    """``formation-jax simulate`` with model = "absolute", form 4, offset points: the CSV is the simulation (the
    compilation is shared with the form-4 run above) and agrees with the relative model."""
    data = configure(FREE, "absolute", 4, True)
    scen = tmp_path / "absolute4.toml"
    scen.write_text(dumps(data))
    out = tmp_path / "traj.csv"
    assert main(["simulate", str(scen), "--out", str(out), "--no-plots", "--no-progress"]) == 0
    csv = fj.read_csv(out)
    traj = fj.simulate(fj.load_scenario(scen), progress_meter=NO_PROGRESS)
    for key in ("t", "p", "v", "q", "w"):
        np.testing.assert_array_equal(csv[key], np.asarray(getattr(traj, key)), err_msg=key)
    rel, _ = runs["free"]
    for k in range(2):
        assert_within_bounds(traj, {a: np.asarray(getattr(rel, a))[:, k] for a in ("p", "v", "q", "w")}, k,
                             "command vs relative")


# ---- gradients: through a whole absolute-model trajectory, and of each new vector field


@pytest.mark.slow
def test_trajectory_gradient_through_absolute_form_4():
    """jax.grad (reverse mode) of a trajectory functional through model = "absolute", form 4 with offset points
    (J2, drag, inputs, rtol = atol = 1e-12), against central differences, as tests/test_gradients.py does for the
    relative model; and the functional does not depend on the reference points (they change the arithmetic only).
    By fj.DiscreteAdjoint, the package's transposed steps (a third of the tracing and compiling of diffrax's
    default RecursiveCheckpointAdjoint here; the two agree to rounding, tests/test_adjoint.py): its closest
    approach closes over the absolute model's parameters, which a custom VJP must not differentiate."""
    import equinox as eqx
    from helpers import DATA, axpy, direction, dot, loss_of

    d = copy.deepcopy(DATA)
    d["simulation"].update(model="absolute", form=4)
    d["leader"]["reference_point_body_m"] = OFFSET_LEADER
    d["followers"][0]["reference_point_body_m"] = OFFSET_FOLLOWERS[0]
    sc = fj.scenario_from_dict(d, "gradient-absolute-4")
    primal = eqx.filter_jit(lambda s: loss_of(fj.simulate(s)))
    grad = eqx.filter_jit(jax.grad(lambda s: loss_of(fj.simulate(s, adjoint=fj.DiscreteAdjoint()))))(sc)
    for select, h in ((lambda p: True, 1e-6), (lambda p: "position_m" in p or "velocity_m_s" in p, 1e-4)):
        dd = direction(sc, select, seed=3)
        fd = (primal(axpy(h, dd, sc)) - primal(axpy(-h, dd, sc))) / (2 * h)
        assert abs(float(fd)) > 1e-3
        np.testing.assert_allclose(float(dot(grad, dd)), float(fd), rtol=1e-4)
    g_points = np.concatenate([np.ravel(grad.leader.reference_point_body_m),
                               np.ravel(grad.followers.reference_point_body_m)])
    g_all = np.concatenate([np.ravel(x) for x in jax.tree.leaves(grad)])
    assert np.max(np.abs(g_points)) < 1e-9 * np.max(np.abs(g_all))




def _scaled(fn, x0):
    """fn(x) checked as g(z) = fn(x0 + s z) / (scale of fn), s the size of each entry of x0, so that one
    finite-difference step suits states spanning 1e-3 (rates) to 7e6 (positions)."""
    s = jnp.abs(x0) + 1e-3
    f0 = fn(x0)
    fs = jnp.abs(f0) + 1e-12 + 1e-6 * jnp.max(jnp.abs(f0))
    return lambda z: fn(x0 + s * z) / fs


def _vector_field_check(field, y, params, inputs=None, seed=0):
    rng = np.random.default_rng(seed)
    y = jax.tree.map(lambda a: a * (1.0 + 1e-3 * rng.normal(size=np.shape(a))), y)  # a generic state
    x0, unravel = ravel_pytree((y, params))
    fn = _scaled(lambda x: ravel_pytree(field(0.0, unravel(x)[0], (unravel(x)[1], inputs)))[0], x0)
    # eager, not jitted: op-by-op compilations are shared between the configurations below, whole-function
    # compilations of the jvp and vjp are not (about 3 times slower in all)
    check_grads(fn, (jnp.zeros_like(x0),), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-6)


GRAD_CONFIGS = [("absolute", 1, False, "free"), ("absolute", 2, False, "free"), ("absolute", 3, True, "free"),
                ("absolute", 4, True, "lvlh"), ("relative-eci", None, False, "free")]


@pytest.mark.parametrize("config", GRAD_CONFIGS, ids=[label(*c[:3]) + "-" + c[3] for c in GRAD_CONFIGS])
def test_vector_field_gradients(config):
    model, form, offset, mode = config
    data = configure(FREE if mode == "free" else LVLH, model, form, offset)
    sc = fj.scenario_from_dict(data)
    prm = model_params(sc)
    if model == "absolute":
        ap = absolute_params(sc, prm)
        _vector_field_check(_absolute.absolute_vector_field, _absolute.absolute_initial_state(sc, ap), ap)
    else:
        ep = _relative_eci.ECIParams(model=prm, raan=sc.orbit.raan_rad)
        _vector_field_check(_relative_eci.relative_eci_vector_field,
                            _relative_eci.relative_eci_initial_state(sc, ep), ep)


def test_constrained_solve_is_the_dense_solve():
    """relative-eci's closed-form (M_gamma + q_t q_t^T)^{-1}, for a unit and for slightly non-unit q."""
    rng = np.random.default_rng(3)
    for scale in (1.0, 1.0 + 1e-6, 0.999):
        A = rng.normal(size=(3, 3))
        J = jnp.asarray(A @ A.T + 0.05 * np.eye(3))
        q = rng.normal(size=4)
        q = jnp.asarray(scale * q / np.linalg.norm(q))
        q_R = rng.normal(size=4)
        R = fj.quaternion.quat_to_matrix(jnp.asarray(q_R / np.linalg.norm(q_R)))
        m = 80.0
        Mg = fj.model_eci.M_gamma(fj.model_eci.J_dagger(R, q), fj.M_f(m, J))
        q_t = jnp.concatenate([jnp.zeros(3), q])
        x = jnp.asarray(rng.normal(size=7))
        np.testing.assert_allclose(np.asarray(_relative_eci.solve_constrained(m, jnp.linalg.inv(J), q, x)),
                                   np.asarray(jnp.linalg.solve(Mg + jnp.outer(q_t, q_t), x)), rtol=1e-10)


@pytest.mark.parametrize("form", [1, 2, 3, 4])
def test_structured_solve_is_eq_64(form):
    """The engine solves eq. 64 through M_o = T^T M_c T (no LU); it equals formation_acceleration's solve."""
    rng = np.random.default_rng(form)
    n = 3
    A = rng.normal(size=(n, 3, 3))
    J = jnp.asarray(A @ np.swapaxes(A, -1, -2) + 0.05 * np.eye(3))
    m = jnp.asarray(rng.uniform(10.0, 200.0, size=n))
    r = jnp.asarray(rng.normal(size=(n, 3)) * (form > 2))
    q = rng.normal(size=(n, 4))
    R = fj.quaternion.quat_to_matrix(jnp.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True)))
    w, v, F = (jnp.asarray(rng.normal(size=(n, k))) for k in (3, 3, 6))
    M, C, V = jax.vmap(lambda *a: _absolute._body_model(form, *a))(m, J, r, R, w, v)
    ref = fj.rigid_body.unstack(fj.rigid_body.formation_acceleration(M, C, V, F))
    inertial = form in (1, 3)
    J_inv = jnp.linalg.inv(J)
    J_inv_f = jnp.einsum("nij,njk,nlk->nil", R, J_inv, R) if inertial else J_inv
    r_f = jnp.einsum("nij,nj->ni", R, r) if inertial else r
    out = jax.vmap(_absolute.spatial_solve)(J_inv_f, m, r_f, F - jnp.einsum("nij,nj->ni", C, V))
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-11, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


# ---- the vector fields agree with the relative model's at the same physical state


@pytest.mark.parametrize("form", [1, 2, 3, 4])
def test_absolute_accelerations_match_the_relative_model(form):
    """At t = 0 the absolute model's follower accelerations, converted to relative coordinates, are the relative
    model's (p'' and w'), with a controller's inputs included: checks every force, torque and frame."""
    from formation_jax._models.relative.dynamics import formation_vector_field, initial_state

    data = configure(FREE, "absolute", form, True)
    data["control"] = {"kind": "pd", "kp": [0.005, 0.004, 0.006, 2e-5, 3e-5, 1e-5],
                       "kd": [0.3, 0.2, 0.25, 1e-3, 2e-3, 1.5e-3], "max_force_N": 0.05, "max_torque_Nm": 1e-3}
    sc = fj.scenario_from_dict(data)
    prm = model_params(sc)
    ap = absolute_params(sc, prm)
    y = _absolute.absolute_initial_state(sc, ap)
    rel = formation_vector_field(0.0, initial_state(sc, prm), (prm, sc.control))

    def relative(t):  # the relative state along the absolute model's straight-line flow
        dy = _absolute.absolute_vector_field(0.0, y, (ap, sc.control))
        yt = jax.tree.map(lambda a, b: a + t * b, y, dy)
        return _absolute.relative_state(yt, ap)[0]

    ys0, ydot = jax.jvp(relative, (0.0,), (1.0,))
    y0 = initial_state(sc, prm)
    for a in ("p", "v", "q", "w"):
        np.testing.assert_allclose(np.asarray(getattr(ys0, a)), np.asarray(getattr(y0, a)), rtol=0, atol=1e-9)
    # first-order terms: p' = v and w' (the linearised flow gives exact first derivatives)
    np.testing.assert_allclose(np.asarray(ydot.p), np.asarray(rel.p), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ydot.v), np.asarray(rel.v), rtol=1e-7, atol=1e-13)
    np.testing.assert_allclose(np.asarray(ydot.w), np.asarray(rel.w), rtol=1e-7, atol=1e-12)


def test_relative_eci_recovers_the_relative_vector_field():
    """x2 = J-dagger (gamma' - b), and gamma'' mapped back gives the relative model's x2' (including the term
    n_b that the seed's gamma' = J x2 drops, and the unit-norm constraint on q)."""
    from formation_jax._models.relative.dynamics import formation_vector_field, initial_state, leader_kinematics

    sc = fj.scenario_from_dict(configure(FREE, "relative-eci", None, False))
    prm = model_params(sc)
    ep = _relative_eci.ECIParams(model=prm, raan=sc.orbit.raan_rad)
    y = _relative_eci.relative_eci_initial_state(sc, ep)
    rel = formation_vector_field(0.0, initial_state(sc, prm), (prm, None))

    def relative(t):
        dy = _relative_eci.relative_eci_vector_field(0.0, y, (ep, None))
        return _relative_eci.relative_state(jax.tree.map(lambda a, b: a + t * b, y, dy), ep)

    ys0, ydot = jax.jvp(relative, (0.0,), (1.0,))
    np.testing.assert_allclose(np.asarray(ys0.v), np.asarray(initial_state(sc, prm).v), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ydot.v), np.asarray(rel.v), rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(np.asarray(ydot.w), np.asarray(rel.w), rtol=1e-8, atol=1e-14)
    # the seed's gamma' = J x2 does not hold for the position rows: gamma' - J x2 = [R_l^i (nu' e_h x p); 0]
    R = _relative_eci._R_l_i(y, prm, ep.raan, leader_kinematics(y, prm))
    p = np.asarray(initial_state(sc, prm).p)
    from formation_jax._orbit.kepler import true_anomaly_rate

    nu_dot = float(true_anomaly_rate(prm.p_orbit, prm.e, y.nu))
    Jx2 = np.asarray(initial_state(sc, prm).v) @ np.asarray(R).T
    np.testing.assert_allclose(np.asarray(y.p_i_dot) - Jx2, nu_dot * np.cross([0, 0, 1.0], p) @ np.asarray(R).T,
                               rtol=1e-12)
    assert np.max(np.abs(np.asarray(y.p_i_dot) - Jx2)) > 1e-3


# ---- the scenario keys


def test_defaults_and_reference_points():
    sc = fj.scenario_from_dict(copy.deepcopy(FREE))
    assert sc.simulation.model == "relative" and sc.simulation.form == 1
    np.testing.assert_array_equal(np.asarray(sc.leader.reference_point_body_m), np.zeros(3))
    np.testing.assert_array_equal(np.asarray(sc.followers.reference_point_body_m), np.zeros((2, 3)))
    sc = fj.scenario_from_dict(configure(FREE, "absolute", 3, True))
    assert sc.simulation.model == "absolute" and sc.simulation.form == 3
    np.testing.assert_array_equal(np.asarray(sc.followers.reference_point_body_m), OFFSET_FOLLOWERS)
    ap = absolute_params(sc)
    np.testing.assert_array_equal(np.asarray(ap.r_c_o), -np.asarray([OFFSET_LEADER] + OFFSET_FOLLOWERS))
    # forms 1 and 2 are about the centre of mass: the point is ignored
    ap1 = absolute_params(fj.scenario_from_dict(configure(FREE, "absolute", 1, True)))
    np.testing.assert_array_equal(np.asarray(ap1.r_c_o), 0.0)


@pytest.mark.parametrize("change,key,words", [
    (lambda d: d["simulation"].update(model="inertial"), "simulation.model", "unknown model"),
    (lambda d: d["simulation"].update(model=3), "simulation.model", "expected a string"),
    (lambda d: d["simulation"].update(model="absolute", form=5), "simulation.form", "one of 1, 2, 3, 4"),
    (lambda d: d["simulation"].update(model="absolute", form=0), "simulation.form", "one of 1, 2, 3, 4"),
    (lambda d: d["simulation"].update(model="absolute", form="4"), "simulation.form", "expected an integer"),
    (lambda d: d["simulation"].update(form=2), "simulation.form", 'only used with model = "absolute"'),
    (lambda d: d["simulation"].update(model="relative-eci", form=1), "simulation.form", "only used"),
    (lambda d: d["leader"].update(reference_point_body_m=[0.0, 1.0]), "leader.reference_point_body_m",
     "expected 3 numbers"),
    (lambda d: d["followers"][1].update(reference_point_body_m=[0.0, "a", 1.0]),
     "followers[1].reference_point_body_m[1]", "expected a number"),
    (lambda d: d["followers"][0].update(reference_point_m=[0.0, 0.0, 1.0]), "followers[0].reference_point_m",
     "unknown key"),
])
def test_bad_keys_name_the_key(change, key, words):
    d = copy.deepcopy(FREE)
    change(d)
    with pytest.raises(fj.ScenarioError) as err:
        fj.scenario_from_dict(d, "bad.toml")
    msg = str(err.value)
    assert msg.startswith(f"bad.toml: {key}:"), msg
    assert words in msg, msg
