"""The persistent compilation cache (formation_jax._cache) and the traced programs kept beside it
(formation_jax._programs): the second run of a command traces and compiles nothing the first one did, and writes
the same bytes, which are also those of a run without any cache; a corrupt or unwritable cache directory gives the
same results with a warning; the environment turns it off; fj.enable_compilation_cache in Python.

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


def run(tmp_path, cache, *extra, env_extra=None, text=SCENARIO):
    env = {**os.environ, "FORMATION_JAX_CACHE_DIR": str(cache)}
    env.pop("EQX_ON_ERROR", None)
    env.update(env_extra or {})
    out = tmp_path / f"run{len(list(tmp_path.glob('run*.csv')))}.csv"
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    r = subprocess.run([sys.executable, "-m", "formation_jax", "simulate", str(scenario), "--out", str(out),
                        "--no-plots", *extra], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    return out.read_bytes(), r


def entries(cache):
    return sorted(p.name for p in cache.iterdir() if p.name.endswith("-cache")) if cache.exists() else []


def programs(cache):
    folder = cache / "programs"
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cache")
    cache = tmp / "cache"
    csv, _ = run(tmp, cache)
    return tmp, cache, csv, entries(cache), programs(cache)


def solve_program(cache, traced):
    """The solve's traced program and its executable among those kept (its StableHLO is the largest)."""
    exported = max((name for name in traced if name.endswith(".exported")),
                   key=lambda name: (cache / "programs" / name).stat().st_size)
    (kept,) = [name for name in traced if name.endswith(".xla") and name.startswith(exported.removesuffix("exported"))]
    return exported, kept


def test_second_run_compiles_nothing_and_writes_the_same_bytes(first):
    tmp, cache, csv, before, traced = first
    # the simulation's own program is kept, traced and compiled, not only small helpers: no figures, so the solve
    # and the check that no follower is below the surface (Trajectory.follower_radius), each with its StableHLO and
    # its executable for this processor
    assert len(traced) == 4 and sorted(name.rsplit(".", 1)[1] for name in traced) == ["exported"] * 2 + ["xla"] * 2
    exported, kept = solve_program(cache, traced)
    assert (cache / "programs" / exported).stat().st_size > 50_000  # the whole solve's StableHLO
    assert (cache / "programs" / kept).stat().st_size > 100_000  # and its machine code
    # also in JAX's compilation cache, compiled from the function traced for the export (its name): this run
    # traced it, so it lowered it from that trace, not from the deserialized program
    assert any(name.startswith("jit_flat-") for name in before), before
    again, r = run(tmp, cache, env_extra={"JAX_LOG_COMPILES": "1"})
    assert again == csv
    assert entries(cache) == before  # nothing new was compiled (a miss writes a new entry)
    assert programs(cache) == traced  # nor traced
    assert "Compiling " not in r.stderr, r.stderr  # nor lowered: not even a single operation, a cache hit or not


def test_a_second_run_with_an_oem_lowers_nothing(tmp_path):
    """``--oem`` turns the trajectory into ECI states (the leader's frame at every output time): kept too, so the
    second run lowers no operation, and writes the same file."""
    text = SCENARIO.replace("[orbit]", '[orbit]\nepoch = "2026-01-01T00:00:00Z"')
    cache, oem = tmp_path / "cache", tmp_path / "f.oem"

    def states():
        return [line for line in oem.read_text().splitlines() if not line.startswith("CREATION_DATE")]

    run(tmp_path, cache, "--oem", str(oem), text=text)
    first = states()
    _, r = run(tmp_path, cache, "--oem", str(oem), text=text, env_extra={"JAX_LOG_COMPILES": "1"})
    assert "Compiling " not in r.stderr, r.stderr
    assert states() == first and len(first) > 2 * 11  # a header and the 11 states of each of the two segments


def test_a_kept_executable_is_run_without_lapack_or_the_compilation_cache(first):
    """The second run loads the kept executable whole: JAX's compilation cache is not read (its entries can go),
    and the solve, which has no LAPACK call, imports no ``scipy.linalg`` (which JAX's LAPACK set-up would)."""
    tmp, cache, csv, _, _ = first
    import shutil

    bare = tmp / "bare-cache"
    shutil.copytree(cache / "programs", bare / "programs")  # only the kept programs and executables
    scenario = tmp / "s.toml"
    out = tmp / "bare.csv"
    code = ("import sys; from formation_jax._cli.main import main; "
            f"rc = main(['simulate', {str(scenario)!r}, '--out', {str(out)!r}, '--no-plots']); "
            "print('SCIPY', 'scipy.linalg' in sys.modules); sys.exit(rc)")
    env = {**os.environ, "FORMATION_JAX_CACHE_DIR": str(bare)}
    env.pop("EQX_ON_ERROR", None)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    assert out.read_bytes() == csv
    assert "SCIPY False" in r.stdout, r.stdout
    assert not [name for name in entries(bare) if name.startswith("jit_call-")]  # the kept solve was not compiled


def test_bytecode_is_kept_in_the_cache_only_where_python_writes_none(tmp_path, monkeypatch):
    from formation_jax._cache import keep_bytecode

    assert keep_bytecode(None) is None
    monkeypatch.setattr(sys, "dont_write_bytecode", False)
    assert keep_bytecode(tmp_path) is None and sys.pycache_prefix is None  # bytecode is written normally
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    monkeypatch.setattr(sys, "pycache_prefix", None)
    restore = keep_bytecode(tmp_path)
    assert sys.pycache_prefix == str(tmp_path / "pycache") and not sys.dont_write_bytecode
    module = tmp_path / "src" / "kept_module_for_the_test.py"
    module.parent.mkdir()
    module.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(module.parent))
    import kept_module_for_the_test  # noqa: F401

    restore()
    assert sys.pycache_prefix is None and sys.dont_write_bytecode
    assert list((tmp_path / "pycache").rglob("kept_module_for_the_test*.pyc"))  # in the cache
    assert not (module.parent / "__pycache__").exists()  # and nothing beside the source
    sys.modules.pop("kept_module_for_the_test", None)


def test_no_cache_and_off_give_the_same_bytes(first):
    tmp, cache, csv, _, _ = first
    assert run(tmp, cache, "--no-cache")[0] == csv  # the plain jitted program: the same bytes
    off = tmp / "off-cache"
    assert run(tmp, "off")[0] == csv and not off.exists()


def test_unwritable_directory_warns_and_gives_the_same_bytes(first, tmp_path):
    _, _, csv, _, _ = first
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out, r = run(tmp_path, blocker / "cache")  # a directory below a regular file cannot be created
    assert out == csv
    assert "compilation cache off" in r.stderr


def test_an_executable_in_jaxs_cache_is_compiled_here_once_and_kept(first):
    """Without its kept executable, the solve's executable would come from JAX's compilation cache, and such an
    executable, serialized again, fails when run: it is compiled here instead, outside that cache, and kept, so the
    next run loads it (and runs it: the same bytes) without lowering it or reading JAX's cache."""
    tmp, cache, csv, before, traced = first
    _, kept = solve_program(cache, traced)
    (cache / "programs" / kept).unlink()
    # the traced program read back and compiled: the same bytes, and its executable kept again and now also in
    # JAX's compilation cache (the first run compiled the function it traced, under another name)
    out, r = run(tmp, cache)
    assert out == csv and (cache / "programs" / kept).exists(), r.stderr
    with_call = entries(cache)
    assert [name for name in with_call if name not in before and name.startswith("jit_call-")], with_call
    (cache / "programs" / kept).unlink()
    out, r = run(tmp, cache)
    assert out == csv and (cache / "programs" / kept).exists(), r.stderr
    assert entries(cache) == with_call  # compiled outside JAX's cache: nothing written there
    again, r = run(tmp, cache, env_extra={"JAX_LOG_COMPILES": "1"})
    assert again == csv, r.stderr
    assert "Persistent compilation cache hit for 'jit_call'" not in r.stderr  # the kept executable, loaded whole


def test_corrupt_entries_are_compiled_again(first):
    # last of the command tests: it corrupts the shared cache in place (JAX keys the entries by the directory too,
    # so a copy elsewhere would only miss)
    tmp, cache, csv, before, traced = first
    for name in before:
        (cache / name).write_bytes(b"not an executable")
    for name in traced:
        (cache / "programs" / name).write_bytes(b"not a program")
    out, r = run(tmp, cache)
    assert out == csv
    assert "Error reading persistent compilation cache entry" in r.stderr  # JAX's warning, then a compile
    assert "cannot be read" in r.stderr and "tracing it again" in r.stderr  # ours, then a trace
    assert "compiling it again" in r.stderr  # the kept executable fails its checksum: never loaded
    again, r = run(tmp, cache)  # the traced program was written again (JAX leaves its corrupt entries as they are)
    assert again == csv and "cannot be read" not in r.stderr


def test_a_program_that_cannot_be_keyed_or_exported_runs_plainly(tmp_path):
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from formation_jax._programs import cached_program, enable_program_cache

    calls = []

    @jax.jit
    def f(x):
        calls.append(1)  # once per trace
        return {"y": 2.0 * x, "n": jnp.sum(x)}

    g = cached_program(f, "test.f")
    try:
        assert enable_program_cache(tmp_path) == str(tmp_path / "programs")
        out = g(np.arange(3.0))
        np.testing.assert_array_equal(out["y"], [0.0, 2.0, 4.0])
        kept = sorted(p.suffix for p in (tmp_path / "programs").iterdir())
        assert kept == [".exported", ".xla"]  # the traced program and its executable
        g(np.arange(3.0))  # the kept program, in memory: no new trace, no new entry
        assert len(calls) == 1 and len(list((tmp_path / "programs").iterdir())) == 2
        h = cached_program(eqx.filter_jit(lambda x, fn: fn(x)), "test.h")
        assert float(h(np.float64(2.0), lambda v: v + 1.0)) == 3.0  # a lambda: keyed by its address, so plain
        assert len(list((tmp_path / "programs").iterdir())) == 2
        cb = cached_program(jax.jit(lambda x: jax.pure_callback(np.sin, jax.ShapeDtypeStruct((), x.dtype), x)),
                            "test.callback")
        assert float(cb(np.float64(0.5))) == np.sin(0.5)  # a host callback: not exportable, plain
        assert len(list((tmp_path / "programs").iterdir())) == 2
    finally:
        enable_program_cache(None)
    assert g(np.arange(3.0))["n"] == 3.0  # off again: fn itself


def test_a_kept_executable_is_checked_before_it_is_loaded_and_is_per_processor(tmp_path, monkeypatch):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from formation_jax import _programs
    from formation_jax._programs import cached_program, enable_program_cache

    f = jax.jit(lambda x: 2.0 * jnp.sin(x))
    x = np.linspace(0.0, 1.0, 5)
    folder = tmp_path / "programs"
    try:
        enable_program_cache(tmp_path)
        want = np.asarray(cached_program(f, "test.kept")(x))
        (xla,) = folder.glob("*.xla")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # read back (a new wrapper holds nothing in memory): no warning
            assert np.array_equal(cached_program(f, "test.kept")(x), want)
        data = bytearray(xla.read_bytes())
        data[len(data) // 2] ^= 0xFF  # damaged in the middle: the same length, other machine code
        xla.write_bytes(bytes(data))
        with pytest.warns(RuntimeWarning, match="checksum"):
            assert np.array_equal(cached_program(f, "test.kept")(x), want)  # compiled again, never loaded
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # and rewritten
            assert np.array_equal(cached_program(f, "test.kept")(x), want)
        monkeypatch.setitem(_programs._state, "machine", "another-processor")
        assert np.array_equal(cached_program(f, "test.kept")(x), want)
        assert len(list(folder.glob("*.xla"))) == 2  # another processor's executable beside this one's
    finally:
        enable_program_cache(None)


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


MC_SCENARIO = SCENARIO + """
[montecarlo]
samples = 12
seed = 5
[montecarlo.dispersion]
position_m = [1.0, 1.0, 1.0]
drag_coefficient = 0.1
"""


def test_montecarlo_command_cold_warm_and_without_cache_write_the_same_bytes(tmp_path):
    """The campaign's chunk program is compiled in the background while the nominal run is (formation_jax._campaigns
    .montecarlo): the cold run, the warm run (nothing traced or compiled again) and a run without any cache write
    the same file."""
    scenario = tmp_path / "mc.toml"
    scenario.write_text(MC_SCENARIO)
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("EQX_ON_ERROR", "XLA_FLAGS")}

    def run_mc(name, cache_dir):
        out = tmp_path / f"{name}.npz"
        r = subprocess.run([sys.executable, "-m", "formation_jax", "montecarlo", str(scenario), "--out", str(out),
                            "--chunk", "8", "--cpu-devices", "2", "--no-plots", "--no-progress"],
                           capture_output=True, text=True, timeout=600,
                           env={**env, "FORMATION_JAX_CACHE_DIR": str(cache_dir), "JAX_PLATFORMS": "cpu"})
        assert r.returncode == 0, r.stderr[-3000:]
        return out.read_bytes()

    cold = run_mc("cold", cache)
    traced, compiled = programs(cache), entries(cache)
    # the nominal solve and the chunk (over both devices), each with its executable
    assert sorted(name.rsplit(".", 1)[1] for name in traced) == ["exported", "exported", "xla", "xla"], traced
    assert run_mc("warm", cache) == cold
    assert programs(cache) == traced and entries(cache) == compiled  # nothing traced or compiled again
    assert run_mc("plain", "off") == cold


EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "seed_tuning.toml")


def test_tune_command_is_cached_and_a_failed_solve_is_a_clear_error(tmp_path):
    """tune and cost read their failures from the cost (NaN-mode checks under the cache): the second tune compiles
    nothing and writes the same gains; a solve that cannot finish is a one-line error and no file."""
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("EQX_ON_ERROR",)}
    env.update(FORMATION_JAX_CACHE_DIR=str(cache), JAX_PLATFORMS="cpu")
    text = open(EXAMPLE).read().replace("horizon_s = 3000.0", "horizon_s = 300.0")
    # averaged over two dispersed samples: the batch's draws are a kept program too
    text = text.replace("samples = 16", "samples = 2") + (
        '\n[montecarlo]\nsamples = 4\nseed = 3\n[montecarlo.dispersion]\nposition_m = [5.0, 5.0, 5.0]\n')
    scenario = tmp_path / "tuning.toml"
    scenario.write_text(text)

    def command(*argv):
        return subprocess.run([sys.executable, "-m", "formation_jax", *argv], capture_output=True, text=True,
                              timeout=600, env=env)

    outs = []
    for name in ("a", "b"):
        env["JAX_LOG_COMPILES"] = "1" if name == "b" else "0"
        r = command("tune", str(scenario), "--out", str(tmp_path / f"{name}.toml"), "--steps", "1", "--no-progress")
        assert r.returncode == 0, r.stderr[-3000:]
        outs.append((tmp_path / f"{name}.toml").read_bytes())
        if name == "a":
            compiled = entries(cache)
    assert outs[0] == outs[1]
    assert entries(cache) == compiled  # the second run compiled nothing
    assert "Compiling " not in r.stderr, r.stderr[-3000:]  # nor lowered a single operation (its loop's ends kept)
    env.pop("JAX_LOG_COMPILES")
    failing = tmp_path / "failing.toml"
    failing.write_text(text.replace("[simulation]", "[simulation]\nmax_steps = 5"))
    # tune with no step still checks the cost of the gains it writes; cost then finds the same program cached
    for argv in (("tune", str(failing), "--out", str(tmp_path / "f.toml"), "--steps", "0", "--no-progress"),
                 ("cost", str(failing))):
        r = command(*argv)
        assert r.returncode != 0 and not (tmp_path / "f.toml").exists()
        line = r.stderr.strip().splitlines()[-1]
        assert "the tracking cost is not finite" in line and "max_steps" in line, r.stderr[-2000:]


def test_import_formation_jax_imports_no_diffrax_and_the_lazy_names_resolve():
    # a command that reads its programs back traces nothing, so it need not import diffrax (docs/commands.md)
    code = ("import sys, formation_jax as fj; assert 'diffrax' not in sys.modules and 'optax' not in sys.modules; "
            "names = ['simulate', 'monte_carlo', 'MonteCarloResult', 'tune', 'tracking_cost', 'DiscreteAdjoint', "
            "'state_transition_matrix', 'linear']; assert set(names) <= set(dir(fj)); "
            "assert all(getattr(fj, n) is not None for n in names) and 'diffrax' in sys.modules; "
            "assert fj.linear.cw_stm is not None and fj.simulate.__module__ == 'formation_jax._solve.simulate'")
    subprocess.run([sys.executable, "-c", code], check=True)
    import formation_jax as fj

    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        fj.no_such_name  # noqa: B018
