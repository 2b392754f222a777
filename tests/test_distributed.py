"""Campaigns over several processes: two real ``jax.distributed`` processes on the loopback, with the defaults a
user has (the compilation cache and the kept programs on, every core), against one process.

Each process is started as a user starts it (``python -m formation_jax montecarlo ... --distributed``, or a
script calling ``jax.distributed.initialize`` and ``fj.monte_carlo``). The two-process run has another device count
than the one-process run, so XLA compiles other programs: results are compared to 1e-12 of their scale, not bit for
bit. The one-process reference and the two processes share one cache directory, as processes on one host do.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCENARIO = """
[orbit]
perigee_altitude_km = 520.0
eccentricity = 0.004
inclination_deg = 63.0
true_anomaly_deg = 40.0

[[followers]]
[followers.initial]
position_m = [25.0, -80.0, 10.0]
velocity_m_s = [0.02, -0.01, 0.015]

[[followers]]
[followers.initial]
position_m = [-40.0, 60.0, -5.0]

[perturbations]
j2 = true

[simulation]
duration_s = 400.0
output_step_s = 50.0

[montecarlo]
samples = 24
seed = 11
[montecarlo.dispersion]
position_m = [2.0, 2.0, 1.0]
velocity_m_s = [0.002, 0.002, 0.001]
"""

API_SCRIPT = """
import sys
import jax
jax.config.update("jax_enable_x64", True)
jax.config.update("jax_num_cpu_devices", 2)
jax.distributed.initialize(coordinator_address=sys.argv[1], num_processes=2, process_id=int(sys.argv[2]))
import formation_jax as fj
result = fj.monte_carlo(fj.load_scenario(sys.argv[3]), progress=False)
assert jax.device_count() == 4, jax.device_count()
if jax.process_index() == 0:
    result.to_npz(sys.argv[4])
jax.distributed.shutdown()
"""

TIMEOUT_S = 600


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(cache) -> dict:
    env = dict(os.environ, FORMATION_JAX_CACHE_DIR=str(cache))  # the user's default: the cache on
    env.pop("XLA_FLAGS", None)
    return env


def _two_processes(make_argv, cache) -> None:
    """Run ``make_argv(coordinator, process_id)`` as two processes at once; both must succeed."""
    coordinator = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen(make_argv(coordinator, i), env=_env(cache), stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for i in (0, 1)]
    outs = []
    try:
        for p in procs:
            outs.append(p.communicate(timeout=TIMEOUT_S)[0])
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for i, (p, out) in enumerate(zip(procs, outs, strict=True)):
        assert p.returncode == 0, f"process {i} failed ({p.returncode}):\n{out[-3000:]}"


def _assert_same_campaign(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.shape == y.shape, k
        if x.dtype.kind == "f":
            finite = np.isfinite(x)
            np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=k)
            scale = max(float(np.max(np.abs(x[finite]), initial=0.0)), 1e-300)
            np.testing.assert_allclose(y[finite], x[finite], rtol=0, atol=1e-12 * scale, err_msg=k)
        else:
            np.testing.assert_array_equal(x, y, err_msg=k)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """The scenario, the shared cache directory and the one-process command's results (every core)."""
    root = tmp_path_factory.mktemp("distributed")
    scenario = root / "swarm.toml"
    scenario.write_text(SCENARIO)
    cache = root / "cache"
    one = root / "one.npz"
    run = subprocess.run([sys.executable, "-m", "formation_jax", "montecarlo", str(scenario), "--out", str(one),
                          "--no-plots", "--no-progress"], env=_env(cache), capture_output=True, text=True,
                         timeout=TIMEOUT_S)
    assert run.returncode == 0, run.stdout + run.stderr
    with np.load(one) as f:
        reference = dict(f)
    assert reference["status"].shape == (24,) and np.all(reference["status"] == 0)
    return root, scenario, cache, reference


@pytest.mark.slow
def test_command_two_processes_write_the_one_process_file(campaign):
    """``formation-jax montecarlo --distributed`` with every default, two processes: process 0 writes the
    one-process file (to 1e-12 of scale), process 1 writes nothing, both exit 0; then once more with the cache
    warm from the first run, the same file."""
    root, scenario, cache, reference = campaign
    out = root / "two.npz"

    def argv(coordinator, i):
        return [sys.executable, "-m", "formation_jax", "montecarlo", str(scenario), "--out", str(out),
                "--no-plots", "--no-progress", "--distributed", "--coordinator", coordinator,
                "--num-processes", "2", "--process-id", str(i)]

    _two_processes(argv, cache)
    with np.load(out) as f:
        first = dict(f)
    _assert_same_campaign(reference, first)
    assert not os.path.exists(str(out) + ".partial")
    assert os.listdir(cache / "programs"), "the kept programs are on"
    out.unlink()
    _two_processes(argv, cache)  # warm: the kept programs and the compilation cache written by the first run
    with np.load(out) as f:
        np.testing.assert_equal(dict(f), first)  # the same programs on the same devices: the same bytes


@pytest.mark.slow
def test_python_api_two_processes(campaign):
    """``fj.monte_carlo`` in two ``jax.distributed`` processes of two CPU devices each gives the one-process
    campaign (to 1e-12 of scale)."""
    root, scenario, cache, reference = campaign
    script = root / "api.py"
    script.write_text(textwrap.dedent(API_SCRIPT))
    out = root / "api.npz"
    _two_processes(lambda coordinator, i: [sys.executable, str(script), coordinator, str(i), str(scenario),
                                           str(out)], cache)
    with np.load(out) as f:
        _assert_same_campaign(reference, dict(f))


def test_distributed_options_need_distributed(tmp_path, capsys):
    """--coordinator, --num-processes and --process-id without --distributed are refused in one line."""
    from formation_jax._cli.main import main

    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO)
    code = main(["montecarlo", str(scenario), "--out", str(tmp_path / "x.npz"), "--process-id", "1", "--no-plots"])
    assert code == 2
    assert "need --distributed" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
