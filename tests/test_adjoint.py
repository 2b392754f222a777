"""fj.DiscreteAdjoint (the transposed accepted Runge-Kutta steps) against forward mode (diffrax.ForwardMode).

Both differentiate the same discrete solution with the step sizes held fixed, so they agree to rounding: a
missing or wrong term of the transposed step (a stage, a tableau entry, the step's dependence on the horizon)
shows up as an O(1) difference. Finite differences are checked in test_control.py, on the default adjoint
(this one); benchmarks/gradients.py also compares it with diffrax's RecursiveCheckpointAdjoint (agreement to
1e-14 on the gains)."""

import copy
import dataclasses
import os
import tomllib

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "seed_tuning.toml")


@pytest.fixture(scope="module")
def scenario():
    with open(EXAMPLE, "rb") as fh:
        data = tomllib.load(fh)
    data = copy.deepcopy(data)
    data["tuning"]["horizon_s"] = 300.0
    data["simulation"].update(duration_s=300.0, output_step_s=300.0)
    # stronger gains than the example's, so the actuator limits and the attitude loop are active within 300 s
    data["control"].update(kp=[0.05, 0.05, 0.05, 2e-3, 2e-3, 2e-3], kd=[2.0, 2.0, 2.0, 4e-3, 4e-3, 4e-3])
    return fj.scenario_from_dict(data, "adjoint.toml")


@eqx.filter_jit
def whole_gradient(sc, adjoint):
    return jax.grad(lambda s: fj.tracking_cost(s, adjoint=adjoint))(sc)


@eqx.filter_jit
def forward_mode_derivatives(sc, tangents, solver):
    """dJ along each of a batch of tangent scenarios, by diffrax.ForwardMode."""
    def jvp(d):
        return jax.jvp(lambda s: fj.tracking_cost(s, adjoint=diffrax.ForwardMode(), solver=solver), (sc,), (d,))[1]

    return jax.vmap(jvp)(tangents)


def random_tangents(sc, n, seed, only=None):
    """``n`` tangent scenarios: every floating-point leaf (or only those ``only`` selects) times a standard
    normal, so each leaf contributes its relative sensitivity $x\\,\\partial J/\\partial x$."""
    leaves, tree = jax.tree.flatten(sc)
    rng = np.random.default_rng(seed)
    keep = (None if only is None else
            {id(x) for x in jax.tree.leaves(only(sc))})
    out = []
    for x in leaves:
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating) or (keep is not None and id(x) not in keep):
            out.append(jnp.zeros((n, *x.shape), x.dtype))
        else:
            out.append(x * jnp.asarray(rng.standard_normal((n, *x.shape))))
    return jax.tree.unflatten(tree, out)


def directional(g, tangents):
    gl = [np.asarray(x) for x in jax.tree.leaves(g)]
    tl = [np.asarray(x) for x in jax.tree.leaves(tangents)]
    return np.array([sum(float(np.vdot(a, d[k])) for a, d in zip(gl, tl, strict=True))
                     for k in range(tl[0].shape[0])])


@pytest.mark.slow
def test_whole_scenario_gradient_matches_forward_mode(scenario):
    g = whole_gradient(scenario, fj.DiscreteAdjoint())
    # every path into the solve is exercised: gains (args), the initial state (y0), the horizon (t1 and the
    # 1/T of the integrand), the model (orbit, masses, drag)
    for leaf in (g.control.kp, g.control.kd, g.followers.position_m, g.tuning.horizon_s, g.orbit.eccentricity,
                 g.followers.mass_kg, g.perturbations.drag_coefficient):
        assert np.all(np.isfinite(leaf)) and np.any(np.asarray(leaf) != 0)
    # random directions over all leaves at once, and over the horizon alone (its d/dt1 term is the one
    # the transposed steps add by hand)
    t_all = random_tangents(scenario, 3, seed=0)
    t_h = random_tangents(scenario, 1, seed=1, only=lambda s: s.tuning.horizon_s)
    tangents = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), t_all, t_h)
    fwd = np.asarray(forward_mode_derivatives(scenario, tangents, diffrax.Tsit5()))
    np.testing.assert_allclose(directional(g, tangents), fwd, rtol=1e-8)
    assert np.all(np.abs(fwd) > 1e-3 * abs(float(fj.tracking_cost(scenario))))


@pytest.mark.slow
def test_other_tableau_and_vmap(scenario):
    # Dopri5: another tableau (7 stages, FSAL) read from diffrax
    dopri = diffrax.Dopri5()
    g = whole_gradient_with(scenario, dopri)
    tangents = random_tangents(scenario, 2, seed=2, only=lambda s: (s.control.kp, s.control.kd))
    fwd = np.asarray(forward_mode_derivatives(scenario, tangents, dopri))
    np.testing.assert_allclose(directional(g, tangents), fwd, rtol=1e-8)
    # under vmap (as fj.tune averages over dispersed scenarios): each member has its own accepted steps
    scales = jnp.array([1.0, 3.0])
    batch = jax.vmap(lambda k: eqx.tree_at(lambda s: s.control.kp, scenario, scenario.control.kp * k))(scales)
    g_batch = eqx.filter_jit(jax.vmap(lambda s: whole_gradient(s, fj.DiscreteAdjoint())))(batch)
    kp_batch = np.asarray(g_batch.control.kp)
    for k, row in zip(scales, kp_batch, strict=True):
        one = eqx.tree_at(lambda s: s.control.kp, scenario, scenario.control.kp * k)
        ref = np.asarray(whole_gradient(one, fj.DiscreteAdjoint()).control.kp)
        np.testing.assert_allclose(row, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(ref)))
    assert not np.allclose(kp_batch[0], kp_batch[1], rtol=1e-3)


@eqx.filter_jit
def whole_gradient_with(sc, solver):
    return jax.grad(lambda s: fj.tracking_cost(s, solver=solver))(sc)


def test_bad_configurations(scenario):
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="DiscreteAdjoint\\(max_steps"):
            fj.DiscreteAdjoint(max_steps=bad)
        with pytest.raises(ValueError, match="DiscreteAdjoint\\(segment_steps"):
            fj.DiscreteAdjoint(segment_steps=bad)
    with pytest.raises(ValueError, match="segment_steps"):
        fj.DiscreteAdjoint(segment_steps=None)
    with pytest.raises(ValueError, match="explicit Runge-Kutta.*Kvaerno5"):
        fj.tracking_cost(scenario, solver=diffrax.Kvaerno5())
    # more steps than it can store: an error that names the limit, not a silently truncated gradient
    with pytest.raises(eqx.EquinoxRuntimeError,
                       match="DiscreteAdjoint: the differentiated solve did not finish within 5 steps"):
        jax.block_until_ready(whole_gradient(scenario, fj.DiscreteAdjoint(max_steps=5)))
    # forward mode needs diffrax.ForwardMode(): JAX refuses a custom-VJP function under jvp
    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(lambda k: fj.tracking_cost(eqx.tree_at(lambda s: s.control.kp, scenario, k)),
                (scenario.control.kp,), (scenario.control.kp,))


# ----------------------------------------------------------------------------------------------
# DiscreteAdjoint through simulate: outputs at every output time, cotangents brought in through the dense
# interpolation of the step that saved each output

TUMBLING = os.path.join(os.path.dirname(__file__), "..", "examples", "tumbling_pair.toml")
"""A tumbling two-follower formation, J2 and drag; outputs fall inside the solver's steps, and the last one at t1 =
13 x 45 s (so the end of the last step, which moves with the duration, is differentiated too)."""


def trajectory_functional(tr):
    """Every output of every state, the leader's included (the attitude through R(q), smooth in q)."""
    R = fj.quaternion.quat_to_matrix(tr.q)
    return (jnp.sum(tr.p * jnp.array([0.3, -0.2, 0.5])) + 40.0 * jnp.sum(tr.v) + 50.0 * jnp.sum(tr.w)
            + 0.1 * jnp.sum(R * jnp.arange(9.0).reshape(3, 3)) + jnp.sum(tr.nu) + jnp.sum(tr.w_l))


@eqx.filter_jit
def simulate_gradient(params, static, adjoint):
    return jax.grad(lambda p: trajectory_functional(fj.simulate(eqx.combine(p, static), adjoint=adjoint)))(params)


@pytest.mark.slow
def test_discrete_adjoint_through_simulate_matches_recursive_checkpointing():
    sc = fj.load_scenario(TUMBLING)
    params, static = eqx.partition(sc, eqx.is_inexact_array)
    # the primal trajectory is the ordinary one (the same solve, to rounding)
    plain, da = fj.simulate(sc), fj.simulate(sc, adjoint=fj.DiscreteAdjoint())
    for name in ("p", "v", "q", "w", "nu", "w_l"):
        np.testing.assert_allclose(getattr(da, name), getattr(plain, name), rtol=1e-12, atol=1e-12, err_msg=name)
    assert int(da.result) == 0 and int(da.stats["num_steps"]) > 0
    ref = simulate_gradient(params, static, diffrax.RecursiveCheckpointAdjoint())
    got = simulate_gradient(params, static, fj.DiscreteAdjoint())
    scale = max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(ref))
    checked = 0
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(ref), jax.tree.leaves(got), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        leaf = float(np.max(np.abs(a))) if a.size else 0.0
        # 1e-8 of each leaf's own gradient; leaves whose gradient is rounding noise (the RAAN: the motion does not
        # depend on it) against 1e-8 of the largest
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-8 * max(leaf, 1e-6 * scale),
                                   err_msg=jax.tree_util.keystr(path))
        checked += leaf > 1e-6 * scale
    assert checked >= 12  # masses, inertias, initial states, elements, drag, the output step and the duration
    # the output times and the end of the last step enter too (checked above, 1e-8 of 1e-6 of the largest)
    assert abs(float(got.simulation.output_step_s)) > 1e-6 * scale
    assert abs(float(got.simulation.duration_s)) > 1.0


@pytest.mark.slow
def test_segmented_adjoint_equals_the_stored_one():
    """``DiscreteAdjoint()`` differentiates in segments (a checkpoint at each segment's start, each earlier segment's
    dense output recomputed in the backward pass): with segments of 16 steps (the tumbling case's 300 s take ~280
    steps, so ~18 segments, rejected steps among them, the last one shorter) it gives the gradient of one stored
    dense output, ``DiscreteAdjoint(max_steps=2048)``, to rounding, with respect to every leaf (the duration and
    the output step included: the last step's end and the output times), and the same trajectory."""
    sc = fj.load_scenario(TUMBLING)
    sc = eqx.tree_at(lambda s: s.simulation.duration_s, sc, jnp.asarray(300.0))
    params, static = eqx.partition(sc, eqx.is_inexact_array)
    segmented = fj.DiscreteAdjoint(segment_steps=16)

    @eqx.filter_jit
    def value_and_grad(params, adjoint):
        def f(p):
            tr = fj.simulate(eqx.combine(p, static), adjoint=adjoint)
            return trajectory_functional(tr), tr
        return jax.value_and_grad(f, has_aux=True)(params)

    (j_ref, tr_ref), ref = value_and_grad(params, fj.DiscreteAdjoint(max_steps=2048))
    (j_seg, tr_seg), got = value_and_grad(params, segmented)
    steps = int(tr_seg.stats["num_steps"])
    assert steps > 10 * segmented.segment_steps, steps
    assert int(tr_seg.stats["num_rejected_steps"]) > 0
    assert steps == int(tr_ref.stats["num_steps"])  # the segments continue one solve: the same steps
    # the same steps from the first (diffrax picks its first step itself): the same trajectory to rounding
    np.testing.assert_allclose(j_seg, j_ref, rtol=1e-14)
    for name in ("p", "v", "q", "w"):
        np.testing.assert_allclose(getattr(tr_seg, name), getattr(tr_ref, name), rtol=1e-14, atol=1e-14)
    scale = max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(ref))
    for (path, a), b in zip(jax.tree_util.tree_leaves_with_path(ref), jax.tree.leaves(got), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        leaf = float(np.max(np.abs(a))) if a.size else 0.0
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-10 * max(leaf, 1e-6 * scale),
                                   err_msg=jax.tree_util.keystr(path))
    assert abs(float(got.simulation.duration_s)) > 1.0 and abs(float(got.simulation.output_step_s)) > 0.0
    # the step limit is the solve's own: a solve that cannot finish within it is an error, never a truncated gradient
    short = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, max_steps=40))
    p_short, s_short = eqx.partition(short, eqx.is_inexact_array)
    with pytest.raises(eqx.EquinoxRuntimeError, match="did not finish within"):
        jax.block_until_ready(eqx.filter_jit(jax.grad(lambda p: trajectory_functional(
            fj.simulate(eqx.combine(p, s_short), adjoint=segmented))))(p_short))


def test_discrete_adjoint_through_simulate_refuses_what_it_cannot_do():
    sc = fj.load_scenario(TUMBLING)
    with pytest.raises(ValueError, match="explicit Runge-Kutta"):
        fj.simulate(sc, adjoint=fj.DiscreteAdjoint(), solver=diffrax.Kvaerno5())


def test_a_diffrax_adjoint_dispatched_by_the_package_and_batched_through_simulate():
    adj = fj.DiscreteAdjoint()
    assert isinstance(adj, diffrax.AbstractAdjoint)
    with pytest.raises(NotImplementedError, match="pass it to fj.simulate"):
        diffrax.diffeqsolve(diffrax.ODETerm(lambda t, y, a: -y), diffrax.Tsit5(), 0.0, 1.0, 0.1, jnp.ones(2),
                            adjoint=adj)
    # batched solves: jax.vmap of the gradient through simulate equals the gradients one at a time
    sc = fj.load_scenario(TUMBLING)
    sc = eqx.tree_at(lambda s: s.simulation.duration_s, sc, jnp.asarray(300.0))

    def g(m):
        s = eqx.tree_at(lambda s: s.followers.mass_kg, sc, m)
        return jax.grad(lambda m: trajectory_functional(fj.simulate(
            eqx.tree_at(lambda s: s.followers.mass_kg, s, m), adjoint=adj)))(m)

    masses = jnp.stack([sc.followers.mass_kg, 1.5 * sc.followers.mass_kg])
    batch = np.asarray(eqx.filter_jit(jax.vmap(g))(masses))
    one = eqx.filter_jit(g)  # one at a time (equal to RecursiveCheckpointAdjoint's gradient: the test above)
    for k in range(2):
        ref = np.asarray(one(masses[k]))
        np.testing.assert_allclose(batch[k], ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))
    assert not np.allclose(batch[0], batch[1], rtol=1e-3)


def test_tune_takes_any_optax_optimizer(scenario):
    r"""The default optimizer is Adam at the scenario's learning rate, started from a kept program (``_start``:
    the log-gains and the state ``optax.adam`` itself starts from); any optax transformation may replace it, with
    its own state: one step of plain gradient descent is $\theta - \alpha\,\partial J/\partial\theta$ on the
    log-gains."""
    import optax

    from formation_jax._campaigns.tuning import _loss, _start

    kp, kd = scenario.control.kp, scenario.control.kd
    theta, state = _start(kp, kd)
    np.testing.assert_array_equal(theta, np.stack([np.log(kp), np.log(kd)]))
    expected = optax.adam(float(scenario.tuning.learning_rate)).init(theta)
    assert jax.tree.structure(state) == jax.tree.structure(expected)
    for got, want in zip(jax.tree.leaves(state), jax.tree.leaves(expected), strict=True):
        assert got.dtype == want.dtype and np.array_equal(got, want)
    alpha = 0.05
    tuned, history = fj.tune(scenario, steps=1, progress=False, optimizer=optax.sgd(alpha))
    J, g = eqx.filter_jit(jax.value_and_grad(_loss))(theta, scenario, None, None)
    np.testing.assert_allclose(history[0], J, rtol=1e-12)
    new = np.asarray(theta) - alpha * np.asarray(g)
    np.testing.assert_allclose(tuned.control.kp, np.exp(new[0]), rtol=1e-12)
    np.testing.assert_allclose(tuned.control.kd, np.exp(new[1]), rtol=1e-12)
    assert np.max(np.abs(alpha * np.asarray(g))) > 1e-6  # the step moved the gains


def test_tune_stores_more_steps_when_a_gradient_needs_them(scenario):
    """A ``DiscreteAdjoint`` too small for the horizon: ``tune`` stores four times as many steps and takes the step
    again, with the result of starting with that many (the same compiled program: equal). Once only, and
    at most to the scenario's own step limit: a solve that fails for another reason (diffrax then runs out of
    steps too) costs one more compilation, not four; beyond that the error is the user's."""
    from formation_jax._campaigns.tuning import _more_steps

    small, big = fj.DiscreteAdjoint(max_steps=40), fj.DiscreteAdjoint(max_steps=160)
    grown, history = fj.tune(scenario, steps=1, progress=False, adjoint=small)
    ref, ref_history = fj.tune(scenario, steps=1, progress=False, adjoint=big)
    np.testing.assert_allclose(history, ref_history, rtol=1e-12)
    np.testing.assert_allclose(grown.control.kp, ref.control.kp, rtol=1e-12)
    # 4 x 10 stored steps are still too few for the horizon (the 40 above): one growth, then the error, naming the
    # limit
    with pytest.raises(eqx.EquinoxRuntimeError, match="did not finish within 40 steps"):
        fj.tune(scenario, steps=1, progress=False, adjoint=fj.DiscreteAdjoint(max_steps=10))
    err = eqx.EquinoxRuntimeError("DiscreteAdjoint: the differentiated solve did not finish within 16 steps ...")
    assert _more_steps(small, scenario, err).max_steps == 160
    assert _more_steps(None, scenario, err).max_steps == 4 * 1024  # tracking_cost's default stores 1024
    capped = dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, max_steps=50))
    assert _more_steps(small, capped, err).max_steps == 50
    for adj, sc, e in ((fj.DiscreteAdjoint(max_steps=50), capped, err), (small, scenario, RuntimeError("other")),
                       (diffrax.RecursiveCheckpointAdjoint(), scenario, err)):
        with pytest.raises(type(e)):
            _more_steps(adj, sc, e)
