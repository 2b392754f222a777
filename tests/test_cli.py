"""The command: formation-jax simulate writes the CSV and the figures, as documented."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

import formation_jax as fj
from formation_jax._cli.main import main
from formation_jax._io.trajectory import CSV_HEADER

SHORT = """
[orbit]
perigee_altitude_km = 250.0
eccentricity = 0.2
inclination_deg = 10.0

[leader]
attitude_mode = "free"
angular_velocity_rad_s = [0.0, 0.01, 0.0]

[[followers]]
[followers.initial]
position_m = [0.0, -10.0, 0.0]
angular_velocity_rad_s = [0.02, -0.03, 0.01]

[[followers]]
mass_kg = 50.0
[followers.initial]
position_m = [5.0, 20.0, -3.0]
attitude = [0.0, 1.0, 0.0, 0.0]

[simulation]
duration_s = 300.0
output_step_s = 60.0
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    scen = d / "short.toml"
    scen.write_text(SHORT)
    cwd = os.getcwd()
    os.chdir(d)
    try:
        rc = main(["simulate", str(scen), "--out", "out/traj.csv", "--plots", "figs", "--no-progress"])
    finally:
        os.chdir(cwd)
    return d, scen, rc


def test_simulate_writes_csv_and_figures(run, capsys):
    d, scen, rc = run
    assert rc == 0
    csv = d / "out" / "traj.csv"
    lines = csv.read_text().splitlines()
    assert lines[0] == CSV_HEADER
    assert len(lines) == 1 + 2 * 6  # two followers x (0, 60, ..., 300)
    for name in ("relative_position_velocity.png", "relative_attitude_angular_velocity.png",
                 "relative_orbital_elements.png"):
        png = d / "figs" / name
        assert png.stat().st_size > 10_000
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_is_the_simulation_in_full_precision(run):
    d, scen, _ = run
    data = fj.read_csv(d / "out" / "traj.csv")
    traj = fj.simulate(fj.load_scenario(scen))
    for key in ("t", "p", "v", "q", "w"):
        np.testing.assert_array_equal(data[key], np.asarray(getattr(traj, key)), err_msg=key)
    assert np.all(data["q"][..., 0] >= 0.0)  # eta >= 0 ...
    np.testing.assert_allclose(data["q"][0, 1], [0.0, 1.0, 0.0, 0.0], atol=1e-15)  # ... here eta = 0 exactly
    np.testing.assert_allclose(np.linalg.norm(data["q"], axis=-1), 1.0, atol=1e-15)
    rows = (d / "out" / "traj.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == [0] * 6 + [1] * 6


def test_help_documents_every_option():
    r = subprocess.run([sys.executable, "-m", "formation_jax", "simulate", "--help"], capture_output=True,
                       text=True)
    assert r.returncode == 0
    documented = set(re.findall(r"^  (--[\w-]+|scenario)\b", r.stdout, flags=re.MULTILINE))  # each entry's name
    for opt in ("--out", "--oem", "--oem-dir", "--aem", "--aem-dir", "--actuators", "--plots", "--no-plots",
                "--progress", "--no-progress", "--max-steps", "--no-cache", "scenario"):
        assert opt in documented, opt
    r = subprocess.run([sys.executable, "-m", "formation_jax", "--help"], capture_output=True, text=True)
    assert "simulate" in r.stdout


def test_the_command_exits_with_main_s_status_and_its_output_flushed(tmp_path):
    """The console entry (formation_jax._cli.main.command) ends the process without the interpreter's teardown:
    the status is main's and everything printed reaches a pipe."""
    r = subprocess.run([sys.executable, "-m", "formation_jax", "simulate", str(tmp_path / "missing.toml"),
                        "--no-plots"], capture_output=True, text=True)
    assert r.returncode == 2 and "missing.toml" in r.stderr, (r.returncode, r.stderr)
    r = subprocess.run([sys.executable, "-m", "formation_jax"], capture_output=True, text=True)
    assert r.returncode == 2 and "simulate" in r.stdout  # no command: the help, on a pipe, then status 2


def test_max_steps_is_a_clear_error(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT)
    rc = main(["simulate", str(scen), "--out", str(tmp_path / "x.csv"), "--no-plots", "--no-progress",
               "--max-steps", "5"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "step limit" in err and len(err.strip().splitlines()) == 1
    assert err.startswith(f"formation-jax: error: {scen}: ")  # names the file, like every other error
    assert not (tmp_path / "x.csv").exists()


def test_progress_bar_speaks_simulated_time_and_closest_approach_is_printed(tmp_path, capsys):
    scen = tmp_path / "s.toml"
    scen.write_text(SHORT)
    rc = main(["simulate", str(scen), "--out", str(tmp_path / "x.csv"), "--no-plots", "--progress"])
    out, err = capsys.readouterr()
    assert rc == 0
    assert "300/300 s simulated" in err and "orbits" in err  # the bar: simulated seconds and orbits
    traj = fj.simulate(fj.load_scenario(scen))
    lines = [line for line in out.splitlines() if "closest approach" in line]
    assert len(lines) == 2  # one per follower, the nearest other follower too
    assert f"{float(traj.min_separation_m[0]):.6g} m" in lines[0] and "to follower 1" in lines[0]
