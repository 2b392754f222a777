"""Controllers, the tracking cost and gain tuning. One battery runs over every registered controller."""

import copy
import os
import re
import tomllib

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj
from formation_jax._cli.main import main
from formation_jax._control import CONTROLLERS, smooth_limit

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "seed_tuning.toml")
with open(EXAMPLE, "rb") as fh:
    SEED_TUNING = tomllib.load(fh)

STRONG = {"kp": [0.5, 0.5, 0.5, 0.01, 0.01, 0.01], "kd": [10.0, 10.0, 10.0, 0.02, 0.02, 0.02]}


def scenario_with(kind, *, gains=STRONG, duration=3000.0, step=100.0, rtol=1e-8, horizon=None):
    data = copy.deepcopy(SEED_TUNING)
    data["control"].update(kind=kind, **gains)
    data["simulation"].update(duration_s=duration, output_step_s=step, rtol=rtol, atol=rtol)
    if horizon is not None:
        data["tuning"]["horizon_s"] = horizon
    return fj.scenario_from_dict(data, f"{kind}.toml")


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_converges_from_the_seed_start_to_the_seed_target(kind):
    sc = scenario_with(kind)
    traj = fj.simulate(sc)
    p_d = np.array([100.0, 70.0, 50.0])
    err_p = np.linalg.norm(np.asarray(traj.p[:, 0]) - p_d, axis=-1)
    err_q = np.asarray(fj.quaternion.attitude_error_angle(traj.q[:, 0], sc.control.attitude))
    assert err_p[0] > 100 and err_q[0] > 3.1  # starts far: 10 m behind, half a turn away
    # J2 on the follower alone is ~1.4 N here: a PD-type law keeps a steady offset of about |F_J2| / kp
    assert np.max(err_p[-5:]) < 5.0, err_p[-5:]
    assert np.max(err_q[-5:]) < 1e-3, err_q[-5:]
    # without control the follower drifts away by kilometres
    free = fj.simulate(eqx.tree_at(lambda s: s.control, sc, None, is_leaf=lambda x: x is None))
    assert np.linalg.norm(np.asarray(free.p[-1, 0]) - p_d) > 1e3


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_actuator_limits_hold(kind):
    sc = scenario_with(kind, duration=600.0, step=5.0)
    traj = fj.simulate(sc)
    prm = fj.model_params(sc)

    def u(t, p, v, q, w, nu, q_l, w_l):
        y = fj.FormationState(nu=nu, q_l=q_l, w_l=w_l, p=p, v=v, q=q, w=w)
        from formation_jax import leader_kinematics

        return sc.control(t, y, leader_kinematics(y, prm), prm)

    F, tau = jax.vmap(u)(traj.t, traj.p, traj.v, traj.q, traj.w, traj.nu, traj.q_l, traj.w_l)
    F, tau = np.linalg.norm(np.asarray(F), axis=-1), np.linalg.norm(np.asarray(tau), axis=-1)
    assert F.max() <= 5.0 and tau.max() <= 0.01
    assert F.max() > 4.9  # saturated at the start: the limit is active


def test_smooth_limit():
    u = jnp.asarray([3.0, 4.0, 0.0])
    np.testing.assert_allclose(jnp.linalg.norm(smooth_limit(u, 1.0)), np.tanh(5.0), rtol=1e-14)
    small = jnp.asarray([1e-7, 0.0, 0.0])
    np.testing.assert_allclose(smooth_limit(small, 1.0), small, rtol=1e-12)
    g = jax.jacfwd(lambda x: smooth_limit(x, 2.0))(jnp.zeros(3))
    np.testing.assert_allclose(g, np.eye(3), atol=1e-15)
    assert smooth_limit(u, None) is u


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_vmap_over_gains(kind):
    sc = scenario_with(kind, duration=600.0, step=300.0)
    scale = jnp.asarray([0.5, 1.0, 2.0])
    costs = jax.vmap(lambda s: fj.tracking_cost(eqx.tree_at(lambda c: c.control.kp, sc, sc.control.kp * s)))(scale)
    one = fj.tracking_cost(eqx.tree_at(lambda c: c.control.kp, sc, sc.control.kp * 2.0))
    np.testing.assert_allclose(costs[2], one, rtol=1e-9)
    assert np.all(np.isfinite(np.asarray(costs))) and len(set(np.asarray(costs).tolist())) == 3


def test_tracking_cost_is_the_time_average():
    """J integrated in the ODE equals the quadrature of the integrand along a dense output grid."""
    sc = scenario_with("pd", duration=600.0, step=1.0, horizon=600.0)
    J = float(fj.tracking_cost(sc))
    traj = fj.simulate(sc)
    w = sc.tuning
    from formation_jax import attitude_error

    e = np.asarray(traj.p[:, 0]) - np.asarray(sc.control.position_m)
    eps = np.asarray(attitude_error(traj.q[:, 0], sc.control.attitude))[:, 1:]
    prm = fj.model_params(sc)
    from formation_jax import leader_kinematics

    def u(t, p, v, q, ww, nu, q_l, w_l):
        y = fj.FormationState(nu=nu, q_l=q_l, w_l=w_l, p=p, v=v, q=q, w=ww)
        return sc.control(t, y, leader_kinematics(y, prm), prm)

    F, tau = jax.vmap(u)(traj.t, traj.p, traj.v, traj.q, traj.w, traj.nu, traj.q_l, traj.w_l)
    u2 = np.sum(np.asarray(F)[:, 0] ** 2, -1) + np.sum(np.asarray(tau)[:, 0] ** 2, -1)
    integrand = (float(w.weight_position) * np.sum(e**2, -1) + float(w.weight_attitude) * np.sum(eps**2, -1)
                 + float(w.weight_control) * u2)
    t = np.asarray(traj.t)
    quad = np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(t)) / 600.0
    np.testing.assert_allclose(J, quad, rtol=1e-3)


def grad_setup(kind):
    sc = scenario_with(kind, gains=STRONG, duration=300.0, step=300.0, rtol=1e-12, horizon=300.0)
    return sc


@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_cost_gradient_matches_finite_differences_and_forward_mode(kind):
    sc = grad_setup(kind)
    J = eqx.filter_jit(fj.tracking_cost)
    grad = eqx.filter_jit(jax.grad(lambda s: fj.tracking_cost(s)))(sc)
    g_kp, g_kd = np.asarray(grad.control.kp), np.asarray(grad.control.kd)
    assert np.all(np.isfinite(g_kp)) and np.all(np.isfinite(g_kd))
    for name in ("kp", "kd"):
        for i in (0, 3):  # translation x and rotation x (the half turn is about x)
            base = getattr(sc.control, name)
            h = 1e-4 * float(base[i])

            def bump(s, dh, name=name, i=i):
                return eqx.tree_at(lambda c: getattr(c.control, name), s, getattr(s.control, name).at[i].add(dh))

            fd = (float(J(bump(sc, h))) - float(J(bump(sc, -h)))) / (2 * h)
            ad = float(getattr(grad.control, name)[i])
            np.testing.assert_allclose(ad, fd, rtol=1e-4, err_msg=f"{kind} {name}[{i}]")
    # forward mode (diffrax.ForwardMode) against reverse mode, along a direction in gain space
    d = eqx.tree_at(lambda s: (s.control.kp, s.control.kd), jax.tree.map(jnp.zeros_like, sc),
                    (sc.control.kp * jnp.linspace(0.5, 1.5, 6), sc.control.kd * jnp.linspace(1.5, 0.5, 6)))
    fwd = eqx.filter_jit(lambda s, d: jax.jvp(lambda x: fj.tracking_cost(x, adjoint=diffrax.ForwardMode()),
                                              (s,), (d,))[1])(sc, d)
    rev = float(jnp.vdot(grad.control.kp, d.control.kp) + jnp.vdot(grad.control.kd, d.control.kd))
    np.testing.assert_allclose(float(fwd), rev, rtol=1e-8)


BAD_CONTROL = [
    ({"kind": "lqr"}, "control.kind"),
    ({"kp": [1.0] * 5}, "control.kp"),
    ({"kd": [1.0] * 7}, "control.kd"),
    ({"kp": [1.0, -1.0, 1.0, 1.0, 1.0, 1.0]}, "control.kp"),
    ({"kd": [1.0, 0.0, 1.0, 1.0, 1.0, 1.0]}, "control.kd"),
    ({"attitude": [0.0, 1.0, 0.1, 0.0]}, "control.attitude"),
    ({"max_force_N": -1.0}, "control.max_force_N"),
    ({"gain": 1.0}, "control.gain"),
]
BAD_TUNING = [
    ({"weight_position": -1.0}, "tuning.weight_position"),
    ({"weight_control": -1e-3}, "tuning.weight_control"),
    ({"learning_rate": 0.0}, "tuning.learning_rate"),
    ({"horizon_s": -5.0}, "tuning.horizon_s"),
    ({"samples": 0}, "tuning.samples"),
    ({"stepz": 3}, "tuning.stepz"),
]


@pytest.mark.parametrize("patch,key", BAD_CONTROL + BAD_TUNING, ids=[k for _, k in BAD_CONTROL + BAD_TUNING])
def test_bad_control_and_tuning_input(patch, key):
    data = copy.deepcopy(SEED_TUNING)
    section = "control" if key.startswith("control") else "tuning"
    data[section].update(patch)
    with pytest.raises(fj.ScenarioError, match=re.escape(key)):
        fj.scenario_from_dict(data, "bad.toml")


def test_missing_gains_and_tuning_without_control():
    data = copy.deepcopy(SEED_TUNING)
    del data["control"]["kp"]
    with pytest.raises(fj.ScenarioError, match="control.kp"):
        fj.scenario_from_dict(data, "bad.toml")
    data = copy.deepcopy(SEED_TUNING)
    del data["control"]
    with pytest.raises(fj.ScenarioError, match="tuning"):
        fj.scenario_from_dict(data, "bad.toml")


def last_number(text):
    return float(re.findall(r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", text)[-1])


@pytest.mark.slow
def test_tune_command_halves_the_cost_and_cost_reproduces_it(tmp_path, capsys):
    out = tmp_path / "tuned.toml"
    assert main(["tune", EXAMPLE, "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    Js = [float(x) for x in re.findall(r"step\s+\d+\s+J = (\S+)", text)]
    assert len(Js) == 100
    J_final = last_number(text)
    assert J_final < 0.5 * Js[0], (Js[0], J_final)
    tuned = fj.load_scenario(out)  # same schema, new gains
    assert not np.allclose(np.asarray(tuned.control.kp), SEED_TUNING["control"]["kp"])
    assert main(["cost", str(out)]) == 0
    J_cost = last_number(capsys.readouterr().out)
    np.testing.assert_allclose(J_cost, J_final, rtol=1e-6)
    # and the tuned file simulates (closed loop) with the command
    assert main(["simulate", str(out), "--out", str(tmp_path / "t.csv"), "--plots", str(tmp_path),
                 "--no-progress"]) == 0


def test_cost_command_needs_control(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text("[[followers]]\n")
    assert main(["cost", str(f)]) != 0
    err = capsys.readouterr().err
    assert "control" in err and len(err.strip().splitlines()) == 1


def test_tuning_draws_the_monte_carlo_samples():
    """With [montecarlo], tune averages J over the first `samples` Monte Carlo samples: the batch it builds is
    sample k of monte_carlo's fold_in draws."""
    data = copy.deepcopy(SEED_TUNING)
    data["tuning"].update(samples=3)
    data["montecarlo"] = {"samples": 10, "seed": 3, "dispersion": {"position_m": [5.0, 5.0, 5.0],
                                                                    "drag_coefficient": 0.2}}
    sc = fj.scenario_from_dict(data, "mc-tuning.toml")
    from formation_jax._campaigns.dispersion import draw_inputs, sample_key
    from formation_jax._campaigns.tuning import dispersed_scenarios

    batch = dispersed_scenarios(sc, 3)
    assert batch.followers.position_m.shape == (3, 1, 3)
    for k in range(3):
        drawn = draw_inputs(sc, sc.montecarlo.dispersion, sample_key(3, k))
        # the same draw by another program (a batch against one call): equal to rounding
        np.testing.assert_allclose(batch.followers.position_m[k], drawn.position_m, rtol=1e-15, atol=0)
        np.testing.assert_allclose(batch.perturbations.drag_coefficient[k], drawn.drag_coefficient, rtol=1e-15)
    assert len({float(x) for x in batch.perturbations.drag_coefficient}) == 3
