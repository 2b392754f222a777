"""Batch Monte Carlo: reproducible draws, physically correct samples, failures isolated and marked, several
devices, checkpoints and resume, the [montecarlo] section's errors and the montecarlo command.

One scenario structure (two followers, 600 s, rtol = atol = 1e-8) and one chunk size (8 per device) throughout, so
each stepping's batch compiles once for the module (the default, ``stepping="auto"``, is shared stepping in one
group of 8 here; ``ind10`` is the independent one); the dispersion values are array leaves and do not recompile.

Bit-for-bit claims are made only where the same compiled program solves the sample (the contract in
``formation_jax._campaigns.montecarlo``: the same call, another sample count, a resumed campaign). Everything else (a
sample re-run alone by ``simulate``, four devices, another machine) is another XLA program, which may round differently;
those comparisons use :data:`ROUNDING`, far below the integration tolerance (1e-8) that a real defect shows at.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import textwrap
import zipfile

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import formation_jax as fj
from formation_jax._campaigns.dispersion import draw_inputs, sample_key
from formation_jax._campaigns.montecarlo import STATUS_BELOW_SURFACE
from formation_jax._cli.main import main
from formation_jax._io.toml_writer import dumps

CHUNK = 8
ROUNDING = {"rtol": 1e-10, "atol": 1e-12}
"""Agreement of one sample between two differently compiled programs: rounding (measured 1e-15 to 1.5e-12
relative) amplified by the adaptive solver, with room; the integration tolerance is 1e-8."""
DISPERSION = {
    "position_m": [1.0, 1.0, 1.0],
    "velocity_m_s": [1e-3, 1e-3, 1e-3],
    "attitude_rad": 0.01,
    "angular_velocity_rad_s": 1e-4,
    "drag_coefficient": 0.2,
    "mass_fraction": 0.01,
    "inertia_fraction": 0.01,
}
BASE = {
    "followers": [{}, {"initial": {"position_m": [0.0, 10.0, 0.0], "attitude": [0.0, 1.0, 0.0, 0.0]}}],
    "simulation": {"duration_s": 600.0, "output_step_s": 60.0, "rtol": 1e-8, "atol": 1e-8, "max_steps": 4096},
    "montecarlo": {"samples": 10, "seed": 3, "keep_out_radius_m": 9.5, "dispersion": DISPERSION},
}
PER_SAMPLE = ("initial_position_m", "initial_velocity_m_s", "initial_attitude", "initial_angular_velocity_rad_s",
              "drag_coefficient", "mass_kg", "inertia_kg_m2", "leader_drag_area_m2", "final_position_m",
              "final_velocity_m_s", "final_attitude", "final_angular_velocity_rad_s", "min_separation_m", "status",
              "num_steps")
OUTPUTS = ("final_position_m", "final_velocity_m_s", "final_attitude", "final_angular_velocity_rad_s",
           "min_separation_m")


def scenario(**dispersion):
    data = copy.deepcopy(BASE)
    data["montecarlo"]["dispersion"].update(dispersion)
    return fj.scenario_from_dict(data)


@pytest.fixture(scope="module")
def sc():
    return scenario()


@pytest.fixture(scope="module")
def mc10(sc):
    return fj.monte_carlo(sc, chunk=CHUNK, progress=False)


@pytest.fixture(scope="module")
def mc20(sc):
    return fj.monte_carlo(sc, samples=20, chunk=CHUNK, progress=False)


@pytest.fixture(scope="module")
def ind10(sc):
    return fj.monte_carlo(sc, chunk=CHUNK, progress=False, stepping="independent")


@pytest.fixture(scope="module")
def bad():
    """Radial position 1-sigma 1000 km: followers drawn below -250 km start inside the Earth."""
    s = scenario(position_m=[1e6, 0.0, 0.0])
    return s, fj.monte_carlo(s, samples=CHUNK, chunk=CHUNK, progress=False, stepping="independent")


@eqx.filter_jit
def draws(sc, dispersion, ks, seed=0):
    """Samples ks of ``seed`` (jitted: one compilation for the module's 4000 draws)."""
    return jax.vmap(lambda k: draw_inputs(sc, dispersion, sample_key(seed, k)))(ks)


def assert_marked(mc):
    """Status 0 <=> every output finite; status != 0 => every output NaN; inputs always finite."""
    ok = mc.status == 0
    for name in OUTPUTS:
        x = getattr(mc, name).reshape(mc.samples, -1)
        assert np.all(np.isfinite(x[ok])), name
        assert np.all(np.isnan(x[~ok])), name
    for name in PER_SAMPLE[:7]:
        assert np.all(np.isfinite(getattr(mc, name))), name


# ----------------------------------------------------------------------------------------------
# Draws


def test_shapes_and_documented_fields(mc10):
    S, n, T = 10, 2, 11
    shapes = {"initial_position_m": (S, n, 3), "initial_velocity_m_s": (S, n, 3), "initial_attitude": (S, n, 4),
              "initial_angular_velocity_rad_s": (S, n, 3), "drag_coefficient": (S,), "mass_kg": (S, n),
              "inertia_kg_m2": (S, n, 3, 3), "final_position_m": (S, n, 3), "final_velocity_m_s": (S, n, 3),
              "final_attitude": (S, n, 4), "final_angular_velocity_rad_s": (S, n, 3), "min_separation_m": (S, n),
              "status": (S,), "t": (T,), "nominal_position_m": (T, n, 3)}
    shapes.update({f"position_error_{s}_m": (T, n) for s in ("mean", "std", "p5", "p50", "p95")})
    for name, shape in shapes.items():
        assert getattr(mc10, name).shape == shape, name
    assert mc10.failures == 0 and mc10.seed == 3 and mc10.keep_out_radius_m == 9.5
    assert (mc10.stepping, mc10.group) == ("shared", CHUNK)  # the default for this scenario, one group per chunk
    assert_marked(mc10)
    np.testing.assert_allclose(mc10.t, 60.0 * np.arange(T))


@pytest.mark.parametrize("stepping", ["auto", "independent"])
def test_sample_k_is_the_same_whatever_the_sample_count(sc, mc10, mc20, ind10, stepping):
    # fold_in(key(seed), k) and groups fixed by the index: the first 10 of 20 samples are the 10 samples, bit for
    # bit (inputs and outputs), in either stepping
    few = mc10 if stepping == "auto" else ind10
    many = mc20 if stepping == "auto" else fj.monte_carlo(sc, samples=20, chunk=CHUNK, progress=False,
                                                          stepping=stepping)
    for name in PER_SAMPLE:
        np.testing.assert_array_equal(getattr(few, name), getattr(many, name)[:10], err_msg=name)
    assert not np.array_equal(many.final_position_m[:10], many.final_position_m[10:])


def test_seed_changes_the_draws(sc, mc10):
    # the same draw outside the batch, by another program: the same to rounding (XLA may fuse the products
    # differently, with or without fused multiply-adds)
    ks = jnp.arange(4000)
    again = jax.tree.map(lambda x: x[4], draws(sc, sc.montecarlo.dispersion, ks, jnp.asarray(mc10.seed)))
    np.testing.assert_allclose(again.position_m, mc10.initial_position_m[4], rtol=1e-15, atol=0)
    np.testing.assert_allclose(again.drag_coefficient, mc10.drag_coefficient[4], rtol=1e-15, atol=0)
    np.testing.assert_allclose(again.inertia_kg_m2, mc10.inertia_kg_m2[4], rtol=1e-14, atol=1e-19)
    other = draws(sc, sc.montecarlo.dispersion, ks, jnp.asarray(mc10.seed + 1))
    assert not np.array_equal(other.position_m[4], again.position_m)


def test_draws_have_the_documented_distribution(sc):
    d = sc.montecarlo.dispersion
    S = 4000
    x = draws(sc, d, jnp.arange(S), jnp.asarray(0))
    f = sc.followers
    dp = np.asarray(x.position_m - f.position_m)
    np.testing.assert_allclose(dp.reshape(-1, 3).std(axis=0), DISPERSION["position_m"], rtol=0.05)
    np.testing.assert_allclose(np.asarray(x.velocity_m_s - f.velocity_m_s).reshape(-1, 3).std(axis=0),
                               DISPERSION["velocity_m_s"], rtol=0.05)
    # attitude: q' = q * q(phi), phi ~ N(0, sigma^2 I): the rotation angle relative to the nominal is |phi|
    angle = np.asarray(jax.vmap(jax.vmap(fj.quaternion.attitude_error_angle))(
        jnp.broadcast_to(f.attitude, x.attitude.shape), x.attitude))
    np.testing.assert_allclose(np.sqrt(np.mean(angle**2) / 3.0), DISPERSION["attitude_rad"], rtol=0.05)
    np.testing.assert_allclose(np.linalg.norm(x.attitude, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(x.drag_coefficient).std(), DISPERSION["drag_coefficient"], rtol=0.05)
    np.testing.assert_allclose(np.asarray(x.mass_kg / f.mass_kg).std(), DISPERSION["mass_fraction"], rtol=0.05)
    J = np.asarray(x.inertia_kg_m2)
    np.testing.assert_array_equal(J, np.swapaxes(J, -1, -2))
    eig = np.linalg.eigvalsh(J)
    assert np.all(eig > 0)
    nominal = np.linalg.eigvalsh(np.asarray(f.inertia_kg_m2[0]))
    # the axial moment (well separated from the others) varies by the relative sigma
    np.testing.assert_allclose((eig[..., 0] / nominal[0]).std(), DISPERSION["inertia_fraction"], rtol=0.1)


def test_drag_coefficient_clipped_and_zero_dispersion_is_nominal(sc):
    big = scenario(drag_coefficient=10.0, **{k: 0.0 if not isinstance(v, list) else [0.0] * 3
                                              for k, v in DISPERSION.items() if k != "drag_coefficient"})
    x = draws(big, big.montecarlo.dispersion, jnp.arange(4000), jnp.asarray(0))
    assert np.all(np.asarray(x.drag_coefficient) >= 0.0) and np.any(np.asarray(x.drag_coefficient) == 0.0)
    f = sc.followers
    for a, b in ((x.position_m, f.position_m), (x.velocity_m_s, f.velocity_m_s), (x.attitude, f.attitude),
                 (x.angular_velocity_rad_s, f.angular_velocity_rad_s), (x.mass_kg, f.mass_kg),
                 (x.inertia_kg_m2, f.inertia_kg_m2)):
        np.testing.assert_array_equal(a, jnp.broadcast_to(b, a.shape))


# ----------------------------------------------------------------------------------------------
# Physics


@pytest.mark.parametrize("k", [0, 7])
def test_resimulating_a_sample_reproduces_its_final_state(sc, ind10, mc10, k):
    # independent stepping: the sample's own steps, so equal to rounding; the default (shared): to the tolerance
    shared, mc10 = mc10, ind10
    member = mc10.member_scenario(sc, k)
    np.testing.assert_array_equal(member.followers.position_m, mc10.initial_position_m[k])
    np.testing.assert_array_equal(member.perturbations.drag_coefficient, mc10.drag_coefficient[k])
    tr = fj.simulate(member)  # another program (one formation, not a vmapped chunk): equal to rounding
    np.testing.assert_allclose(tr.p[-1], mc10.final_position_m[k], **ROUNDING)
    np.testing.assert_allclose(tr.v[-1], mc10.final_velocity_m_s[k], **ROUNDING)
    np.testing.assert_allclose(tr.q[-1], mc10.final_attitude[k], **ROUNDING)
    np.testing.assert_allclose(tr.w[-1], mc10.final_angular_velocity_rad_s[k], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(tr.min_separation_m, mc10.min_separation_m[k], **ROUNDING)
    np.testing.assert_allclose(tr.p[-1], shared.final_position_m[k], rtol=0, atol=1e-4)
    assert not np.allclose(tr.p[-1], shared.final_position_m[k], **ROUNDING)  # another step sequence


def test_statistics_over_samples(sc, mc10):
    nominal = fj.simulate(sc)
    np.testing.assert_array_equal(mc10.nominal_position_m, nominal.p)
    np.testing.assert_allclose(mc10.final_position_error_m(),
                               np.linalg.norm(mc10.final_position_m - nominal.p[-1], axis=-1))
    err_T = mc10.final_position_error_m()
    np.testing.assert_allclose(mc10.position_error_mean_m[-1], err_T.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(mc10.position_error_std_m[-1], err_T.std(axis=0), rtol=1e-12)
    np.testing.assert_allclose(mc10.position_error_p50_m[-1], np.median(err_T, axis=0), rtol=1e-12)
    assert np.all(mc10.position_error_p5_m <= mc10.position_error_p50_m)
    assert np.all(mc10.position_error_p50_m <= mc10.position_error_p95_m)
    expected = int(np.sum(np.any(mc10.min_separation_m < 9.5, axis=1)))
    assert mc10.keep_out_violations == expected
    text = mc10.summary()
    assert "failures (status != 0): 0" in text and f"keep-out violations (min separation < 9.5 m): {expected}" in text


def test_a_bad_sample_is_reported_and_the_others_are_unchanged(sc, bad):
    s, mc = bad
    failed = mc.status != 0
    assert 0 < np.sum(failed) < mc.samples, mc.status
    # a follower drawn inside the Earth: reported, by the surface check or the solver (stiff drag below 0 km)
    r_l0 = float(s.orbit.semi_major_axis_m * (1.0 - s.orbit.eccentricity))  # perigee, true anomaly 0
    inside = np.any(np.linalg.norm(mc.initial_position_m + [r_l0, 0.0, 0.0], axis=-1) < 6378137.0, axis=1)
    assert np.all(failed[inside])
    assert set(np.unique(mc.status[failed])) <= {1, STATUS_BELOW_SURFACE}
    assert_marked(mc)
    # every good sample is what it is alone, to rounding (another program): a bad neighbour in the vmapped chunk
    # does not touch it (shared steps would move it by ~1e-8 relative, 100 times ROUNDING)
    for k in np.flatnonzero(~failed):
        tr = fj.simulate(mc.member_scenario(s, int(k)))
        np.testing.assert_allclose(tr.p[-1], mc.final_position_m[k], **ROUNDING)
    assert "status" in mc.summary()


# ----------------------------------------------------------------------------------------------
# Shared stepping


def test_the_default_stepping_is_decided_by_the_scenario():
    from formation_jax._campaigns.montecarlo import resolve_stepping

    def with_(**simulation_or_perturbations):
        data = copy.deepcopy(BASE)
        for table, kw in simulation_or_perturbations.items():
            data.setdefault(table, {}).update(kw)
        return fj.scenario_from_dict(data)

    assert resolve_stepping(with_()) == "shared"
    assert resolve_stepping(with_(perturbations={"j2": True, "drag": True})) == "shared"
    assert resolve_stepping(with_(simulation={"model": "absolute"})) == "independent"
    assert resolve_stepping(with_(simulation={"model": "relative-eci"})) == "independent"
    assert resolve_stepping(with_(perturbations={"leader": True})) == "independent"
    for stepping in ("independent", "shared"):
        assert resolve_stepping(with_(), stepping) == stepping
    with pytest.raises(ValueError, match="perturbations.leader"):
        resolve_stepping(with_(perturbations={"leader": True}), "shared")


def test_shared_stepping_agrees_to_tolerance(sc, mc10, ind10, bad):
    sh = fj.monte_carlo(sc, chunk=CHUNK, progress=False, stepping="shared", group=CHUNK)
    assert sh.group == CHUNK and "groups of 8" in sh.summary()
    for name in PER_SAMPLE:  # the default here: the same program
        np.testing.assert_array_equal(getattr(sh, name), getattr(mc10, name))
    mc10 = ind10
    for name in PER_SAMPLE[:7]:
        np.testing.assert_array_equal(getattr(sh, name), getattr(mc10, name))
    assert sh.failures == 0
    assert np.all(sh.num_steps[:CHUNK] == sh.num_steps[0]) and sh.num_steps[0] >= np.median(mc10.num_steps)  # group
    assert np.all(sh.num_steps[CHUNK:] == sh.num_steps[CHUNK])  # the second group (samples 8, 9 of 16) its own
    # sample k does not depend on the sample count (bit for bit: the same program, two groups of 4 per chunk)
    sh4 = fj.monte_carlo(sc, samples=3, chunk=CHUNK, progress=False, stepping="shared", group=CHUNK // 2)
    sh4b = fj.monte_carlo(sc, samples=11, chunk=CHUNK, progress=False, stepping="shared", group=CHUNK // 2)
    for name in PER_SAMPLE:
        np.testing.assert_array_equal(getattr(sh4, name), getattr(sh4b, name)[:3])
    assert not np.array_equal(sh4.final_position_m, sh.final_position_m[:3])  # the group does matter (at 1e-8)
    # rtol = 1e-8 on a state of ~1e3 m: agreement to a few 1e-5 m
    np.testing.assert_allclose(sh.final_position_m, mc10.final_position_m, rtol=0, atol=1e-4)
    np.testing.assert_allclose(sh.final_attitude, mc10.final_attitude, rtol=0, atol=1e-8)
    # a bad sample is frozen at the surface and reported; it does not stop the chunk
    s, ind = bad
    shb = fj.monte_carlo(s, samples=CHUNK, chunk=CHUNK, progress=False, stepping="shared", group=CHUNK)
    np.testing.assert_array_equal(shb.status != 0, ind.status != 0)
    assert np.all(shb.status[shb.status != 0] == STATUS_BELOW_SURFACE)
    assert_marked(shb)
    np.testing.assert_allclose(shb.final_position_m, ind.final_position_m, rtol=0, atol=1e-3)


# ----------------------------------------------------------------------------------------------
# Several devices


def test_four_cpu_devices_give_the_same_results_to_rounding(tmp_path, mc10):
    # the same per-device program shapes (8 samples per device), but another executable: equal to rounding (bit for
    # bit on the machines measured, which XLA does not promise); the draws are integer arithmetic and one conversion
    out = tmp_path / "four.npz"
    script = textwrap.dedent(f"""
        import copy, json, sys
        import jax
        jax.config.update("jax_enable_x64", True)
        import formation_jax as fj  # before the first computation: it adds its XLA option to XLA_FLAGS
        assert jax.device_count() == 4, jax.devices()
        data = json.loads(sys.argv[1])
        mc = fj.monte_carlo(fj.scenario_from_dict(data), chunk={CHUNK}, progress=False)
        mc.to_npz(sys.argv[2])
    """)
    import json

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", script, json.dumps(BASE), str(out)], env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    four = fj.MonteCarloResult.load(out)
    np.testing.assert_array_equal(four.status, mc10.status)
    for name in PER_SAMPLE[:7] + OUTPUTS:
        np.testing.assert_allclose(getattr(four, name), getattr(mc10, name), err_msg=name, **ROUNDING)


# ----------------------------------------------------------------------------------------------
# Checkpoints and resume


class Killed(Exception):
    """Stands for a process killed after a chunk was written."""


def interrupted(monkeypatch, sc, directory, after, **kw):
    """Run until ``after`` chunks are on disk, then stop as a kill would (no clean-up runs)."""
    real = fj._campaigns.checkpoint.Checkpoint.save
    count = {"n": 0}

    def save(self, c, arrays):
        real(self, c, arrays)
        count["n"] += 1
        if count["n"] == after:
            raise Killed

    with monkeypatch.context() as m:
        m.setattr(fj._campaigns.checkpoint.Checkpoint, "save", save)
        with pytest.raises(Killed):
            fj.monte_carlo(sc, chunk=CHUNK, progress=False, checkpoint=directory, **kw)


def test_an_interrupted_campaign_resumes_to_the_same_result(sc, mc20, tmp_path, monkeypatch, capsys):
    ck = tmp_path / "ck"
    interrupted(monkeypatch, sc, ck, after=2, samples=20)
    assert sorted(os.listdir(ck)) == ["campaign.json", "chunk-000000.npz", "chunk-000001.npz"]
    capsys.readouterr()
    again = fj.monte_carlo(sc, samples=20, chunk=CHUNK, progress=False, checkpoint=ck)
    assert capsys.readouterr().err.strip() == "resuming: 16 of 20 samples already done"
    assert not ck.exists()  # nothing partial is left after success
    for name in mc20.arrays():
        np.testing.assert_array_equal(getattr(again, name), getattr(mc20, name), err_msg=name)
    # a finished checkpoint kept on request resumes everything; a corrupt chunk file is solved again
    kept = fj.monte_carlo(sc, samples=20, chunk=CHUNK, progress=False, checkpoint=ck, keep_checkpoint=True)
    (ck / "chunk-000001.npz").write_bytes(b"not a zip file")
    capsys.readouterr()
    third = fj.monte_carlo(sc, samples=20, chunk=CHUNK, progress=False, checkpoint=ck)
    assert capsys.readouterr().err.strip() == "resuming: 12 of 20 samples already done"
    for name in ("final_position_m", "status", "position_error_p95_m"):
        np.testing.assert_array_equal(getattr(kept, name), getattr(mc20, name))
        np.testing.assert_array_equal(getattr(third, name), getattr(mc20, name))


@pytest.mark.parametrize("change", [{"seed": 4}, {"max_steps": 2048}, {"stepping": "independent"},
                                    {"scenario": True}])
def test_a_changed_campaign_does_not_resume_silently(sc, mc20, tmp_path, monkeypatch, change):
    ck = tmp_path / "ck"
    interrupted(monkeypatch, sc, ck, after=1, samples=20)
    kw = {"samples": 20, **change}
    other = sc
    if kw.pop("scenario", False):  # one number of the scenario changed: another campaign
        other = eqx.tree_at(lambda s: s.followers.mass_kg, sc, sc.followers.mass_kg * (1.0 + 1e-15))
    with pytest.raises(fj.CheckpointMismatch, match="different campaign") as info:
        fj.monte_carlo(other, chunk=CHUNK, progress=False, checkpoint=ck, **kw)
    assert str(ck) in str(info.value) and "restart=True" in str(info.value) and "\n" not in str(info.value)
    assert (ck / "chunk-000000.npz").exists()  # refused: nothing was touched
    if change == {"seed": 4}:
        fresh = fj.monte_carlo(other, chunk=CHUNK, progress=False, checkpoint=ck, restart=True, **kw)
        assert not ck.exists()
        assert not np.array_equal(fresh.initial_position_m, mc20.initial_position_m)


def test_a_larger_campaign_resumes_from_a_smaller_ones_chunks(sc, mc20, tmp_path, monkeypatch, capsys):
    # chunks are stored whole (samples past the count too): 20 samples interrupted after chunks 0 and 1, then 24
    ck = tmp_path / "ck"
    interrupted(monkeypatch, sc, ck, after=2, samples=20)
    capsys.readouterr()
    more = fj.monte_carlo(sc, samples=24, chunk=CHUNK, progress=False, checkpoint=ck)
    assert capsys.readouterr().err.strip() == "resuming: 16 of 24 samples already done"
    for name in PER_SAMPLE:
        np.testing.assert_array_equal(getattr(more, name)[:20], getattr(mc20, name), err_msg=name)


def test_a_checkpoint_directory_of_other_files_is_refused(sc, tmp_path):
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "notes.txt").write_text("mine")
    with pytest.raises(fj.CheckpointMismatch, match="holds no campaign.json"):
        fj.monte_carlo(sc, chunk=CHUNK, progress=False, checkpoint=ck)
    assert (ck / "notes.txt").read_text() == "mine"


def test_host_memory_per_sample(mc10):
    from formation_jax._campaigns.montecarlo import host_bytes_per_sample

    n, T = mc10.num_followers, mc10.t.shape[0]
    per = sum(v[0].nbytes for k, v in mc10.arrays().items() if k in PER_SAMPLE)
    assert host_bytes_per_sample(mc10) == per + 8 * T * n == 8 * (37 * n + 2) + 4 + 8 + 8 * T * n


@pytest.mark.slow
def test_command_killed_part_way_resumes_to_the_same_bytes(scenario_file, tmp_path, monkeypatch, capsys):
    """The command killed with SIGKILL while it runs, then run again: it resumes and writes the bytes of an
    uninterrupted run; neither a truncated file nor a checkpoint is left."""
    import signal
    import time

    samples = 1600  # 200 chunks of 8: long enough to be killed part-way
    argv = ["montecarlo", str(scenario_file), "--chunk", str(CHUNK), "--samples", str(samples), "--no-plots",
            "--no-progress"]
    out = tmp_path / "killed.npz"
    partial = tmp_path / "killed.npz.partial"
    cmd = [sys.executable, "-m", "formation_jax", *argv, "--out", str(out)]
    # one CPU device, as in this process, whose uninterrupted run is compared byte for byte below
    cmd += ["--cpu-devices", "1"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.exists() and len([f for f in os.listdir(partial) if f.startswith("chunk-")]) >= 3:
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the command ended before it could be killed: raise samples"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    assert not out.exists() and partial.exists()
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    done = int(again.stderr.split("resuming: ")[1].split(" of ")[0])
    assert f"resuming: {done} of {samples} samples already done" in again.stderr and 3 * CHUNK <= done < samples
    assert sorted(os.listdir(tmp_path)) == ["killed.npz"]
    # the uninterrupted run, in this process (the same program)
    monkeypatch.chdir(tmp_path)
    assert main(argv + ["--out", "whole.npz", "--no-checkpoint"]) == 0
    assert (tmp_path / "whole.npz").read_bytes() == out.read_bytes()


def test_the_command_uses_every_core_by_default(scenario_file, tmp_path, mc10):
    """A fresh command gives JAX one CPU device per usable core (here forced to 2 with --cpu-devices, as the default
    would on a 2-core machine): the samples agree with this process's one-device run to rounding."""
    from formation_jax._cli.montecarlo import usable_cores

    assert usable_cores() >= 1
    out = tmp_path / "two.npz"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | {"JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-m", "formation_jax", "montecarlo", str(scenario_file), "--chunk",
                        str(CHUNK), "--samples", "10", "--no-plots", "--no-progress", "--no-checkpoint",
                        "--cpu-devices", "2", "--out", str(out)], env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "on 2 device(s)" in r.stdout
    with np.load(out) as data:
        for name in OUTPUTS:
            np.testing.assert_allclose(data[name], getattr(mc10, name), **ROUNDING, err_msg=name)


# ----------------------------------------------------------------------------------------------
# Errors


BAD_KEYS = [
    ({"samples": 10, "sample": 3}, "montecarlo.sample"),
    ({"dispersion": {"positon_m": [1.0, 1.0, 1.0]}}, "montecarlo.dispersion.positon_m"),
    ({"samples": 0}, "montecarlo.samples"),
    ({"samples": 2.5}, "montecarlo.samples"),
    ({"samples": True}, "montecarlo.samples"),
    ({"seed": -1}, "montecarlo.seed"),
    ({"keep_out_radius_m": -1.0}, "montecarlo.keep_out_radius_m"),
    ({"dispersion": {"position_m": [1.0, -1.0, 1.0]}}, "montecarlo.dispersion.position_m[1]"),
    ({"dispersion": {"position_m": [1.0, 1.0]}}, "montecarlo.dispersion.position_m"),
    ({"dispersion": {"attitude_rad": -0.1}}, "montecarlo.dispersion.attitude_rad"),
    ({"dispersion": {"drag_coefficient": "0.2"}}, "montecarlo.dispersion.drag_coefficient"),
    ({"dispersion": 3}, "montecarlo.dispersion"),
    ({"dispersion": {"mass_fraction": float("nan")}}, "montecarlo.dispersion.mass_fraction"),
]


@pytest.mark.parametrize(("table", "key"), BAD_KEYS, ids=[k for _, k in BAD_KEYS])
def test_bad_montecarlo_keys_name_the_key(table, key):
    data = {"followers": [{}], "montecarlo": table}
    with pytest.raises(fj.ScenarioError) as info:
        fj.scenario_from_dict(data, source="mc.toml")
    msg = str(info.value)
    assert msg.startswith(f"mc.toml: {key}:"), msg
    assert "\n" not in msg


def test_defaults():
    sc = fj.scenario_from_dict({"followers": [{}], "montecarlo": {}})
    m = sc.montecarlo
    assert m.samples == 1000 and m.seed == 0 and m.keep_out_radius_m is None
    for leaf in jax.tree.leaves(m.dispersion):
        np.testing.assert_array_equal(leaf, 0.0)
    assert fj.scenario_from_dict({"followers": [{}]}).montecarlo is None


def test_monte_carlo_argument_errors(sc):
    with pytest.raises(ValueError, match=r"\[montecarlo\]"):
        fj.monte_carlo(fj.scenario_from_dict({"followers": [{}]}))
    with pytest.raises(ValueError, match="stepping"):
        fj.monte_carlo(sc, stepping="lockstep")
    with pytest.raises(ValueError, match="chunk"):
        fj.monte_carlo(sc, chunk=0)
    with pytest.raises(ValueError, match="group"):
        fj.monte_carlo(sc, stepping="shared", group=0)
    with pytest.raises(ValueError, match="group is for shared stepping only"):
        fj.monte_carlo(sc, stepping="independent", group=4)
    absolute = fj.scenario_from_dict({**BASE, "simulation": {**BASE["simulation"], "model": "absolute"}})
    with pytest.raises(ValueError, match='simulation.model = "absolute" needs stepping="independent"'):
        fj.monte_carlo(absolute, stepping="shared")
    with pytest.raises(ValueError, match=r'stepping="auto" is "independent" here: stepping="shared" integrates'):
        fj.monte_carlo(absolute, group=4)
    with pytest.raises(ValueError, match="samples"):
        fj.monte_carlo(sc, samples=0)


# ----------------------------------------------------------------------------------------------
# The command


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mc") / "mc.toml"
    path.write_text(dumps(BASE))
    return path


def test_command_writes_a_deterministic_npz_and_figures(scenario_file, tmp_path, capsys, monkeypatch, mc10):
    monkeypatch.chdir(tmp_path)
    argv = ["montecarlo", str(scenario_file), "--chunk", str(CHUNK), "--no-progress"]
    assert main(argv + ["--out", "a/mc.npz", "--plots", "figs"]) == 0
    out = capsys.readouterr().out
    assert "failures (status != 0): 0" in out and "keep-out violations" in out and "final position error" in out
    # the figures are those drawn from the result (the scatter was sent to be drawn before the statistics)
    from formation_jax.plots import save_montecarlo_figures

    drawn = save_montecarlo_figures(mc10, tmp_path / "here")
    assert sorted(os.listdir("figs")) == sorted(os.path.basename(p) for p in drawn)
    for path in drawn:
        with open(path, "rb") as here, open(os.path.join("figs", os.path.basename(path)), "rb") as there:
            assert here.read() == there.read(), path
    assert main(argv + ["--out", "b.npz", "--no-plots"]) == 0
    assert sorted(os.listdir(".")) == ["a", "b.npz", "figs", "here"]  # no checkpoint, no temporary file left
    with open("a/mc.npz", "rb") as fa, open("b.npz", "rb") as fb:
        assert fa.read() == fb.read()
    with zipfile.ZipFile("b.npz") as zf:  # no timestamps: fixed entry dates
        assert {i.date_time for i in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    with np.load("b.npz") as data:
        for name in PER_SAMPLE + ("t",) + tuple(f"position_error_{s}_m" for s in ("mean", "std", "p5", "p50", "p95")):
            np.testing.assert_array_equal(data[name], getattr(mc10, name), err_msg=name)
    # --samples and --seed override the file
    assert main(argv + ["--out", "c.npz", "--no-plots", "--samples", "4", "--seed", "3"]) == 0
    with np.load("c.npz") as data:
        assert data["status"].shape == (4,)
        np.testing.assert_array_equal(data["final_position_m"], mc10.final_position_m[:4])


def test_command_errors_are_one_line(scenario_file, tmp_path, capsys):
    plain = tmp_path / "plain.toml"
    plain.write_text(dumps({"followers": [{}]}))
    assert main(["montecarlo", str(plain), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "[montecarlo]" in err and str(plain) in err
    bad = tmp_path / "bad.toml"
    bad.write_text(dumps({"followers": [{}], "montecarlo": {"dispersion": {"mass": 0.1}}}))
    assert main(["montecarlo", str(bad), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "montecarlo.dispersion.mass" in err
    assert main(["montecarlo", str(scenario_file), "--out", str(tmp_path / "x.npz"), "--samples", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "formation-jax: error: --samples must be >= 1, got 0"
    for extra, message in ((["--stepping", "independent", "--group", "4"], "--group needs shared stepping"),
                           (["--stepping", "shared", "--group", "0"], "--group must be >= 1, got 0")):
        assert main(["montecarlo", str(scenario_file), "--out", str(tmp_path / "x.npz"), *extra]) == 2
        assert capsys.readouterr().err.strip() == f"formation-jax: error: {message}"
