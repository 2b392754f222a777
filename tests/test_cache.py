"""The persistent compilation cache (formation_jax._cache): the second run of a command compiles nothing the first
one compiled, and writes the same bytes; a corrupt or unwritable cache directory gives the same results with a
warning; the environment turns it off; fj.enable_compilation_cache in Python.

Each command runs in a subprocess with its own cache directory (the test process keeps the cache off: conftest)."""

import os
import subprocess
import sys
import warnings

import pytest

SCENARIO = """
[orbit]
semi_major_axis_km = 7000.0
eccentricity = 0.01
[[followers]]
[followers.initial]
position_m = [0.0, -20.0, 5.0]
[simulation]
duration_s = 600.0
output_step_s = 60.0
"""


def run(tmp_path, cache, *extra, env_extra=None):
    env = {**os.environ, "FORMATION_JAX_CACHE_DIR": str(cache)}
    env.pop("EQX_ON_ERROR", None)
    env.update(env_extra or {})
    out = tmp_path / f"run{len(list(tmp_path.glob('run*.csv')))}.csv"
    scenario = tmp_path / "s.toml"
    scenario.write_text(SCENARIO)
    r = subprocess.run([sys.executable, "-m", "formation_jax", "simulate", str(scenario), "--out", str(out),
                        "--no-plots", *extra], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    return out.read_bytes(), r


def entries(cache):
    return sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache")) if cache.exists() else []


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cache")
    cache = tmp / "cache"
    csv, _ = run(tmp, cache)
    return tmp, cache, csv, entries(cache)


def test_second_run_compiles_nothing_and_writes_the_same_bytes(first):
    tmp, cache, csv, before = first
    # the simulation's own program is in the cache, not only small helpers
    assert any(name.startswith("jit__solve-") for name in before), before
    again, _ = run(tmp, cache)
    assert again == csv
    assert entries(cache) == before  # nothing new was compiled (a miss writes a new entry)


def test_no_cache_and_off_give_the_same_bytes(first):
    tmp, cache, csv, _ = first
    assert run(tmp, cache, "--no-cache")[0] == csv
    off = tmp / "off-cache"
    assert run(tmp, "off")[0] == csv and not off.exists()


def test_unwritable_directory_warns_and_gives_the_same_bytes(first, tmp_path):
    _, _, csv, _ = first
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out, r = run(tmp_path, blocker / "cache")  # a directory below a regular file cannot be created
    assert out == csv
    assert "compilation cache off" in r.stderr


def test_corrupt_entries_are_compiled_again(first):
    # last of the command tests: it corrupts the shared cache in place (JAX keys the entries by the directory too,
    # so a copy elsewhere would only miss)
    tmp, cache, csv, before = first
    for name in before:
        (cache / name).write_bytes(b"not an executable")
    out, r = run(tmp, cache)
    assert out == csv
    assert "Error reading persistent compilation cache entry" in r.stderr  # JAX's warning, then a compile


def test_python_call(tmp_path, monkeypatch):
    import jax

    from formation_jax._cache import cache_directory, enable_compilation_cache

    monkeypatch.setenv("FORMATION_JAX_CACHE_DIR", "off")
    assert cache_directory() is None and enable_compilation_cache() is None
    monkeypatch.delenv("FORMATION_JAX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_directory() == str(tmp_path / "xdg" / "formation-jax")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert enable_compilation_cache(blocker / "sub") is None
    assert any("cannot be written" in str(w.message) for w in caught)
    before = jax.config.jax_compilation_cache_dir
    try:
        assert enable_compilation_cache(tmp_path / "c") == str(tmp_path / "c")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
