"""What a user sees: the whole ``formation-jax`` command's wall time, start-up included, with an empty compilation
cache (cold), the same command again (warm) and without the cache, against the one-formation-at-a-time scipy loop.

Every run is a fresh ``python -m formation_jax ...`` subprocess (``FORMATION_JAX_CACHE_DIR`` pointing at a new
temporary directory for the cold run, the same one for the warm run); the wall time is that of the whole process:
interpreter start, imports, scenario loading, tracing, compiling (or loading from the cache), solving and writing
the files and figures. The floor is the time Python needs to import jax, formation_jax and matplotlib, measured the
same way.

- ``simulate``: the built-in seed scenario (one orbit, 7500 s, rtol 1e-10), CSV and three figures.
- ``montecarlo``: the seed scenario with J2 and drag, one orbit, rtol = atol = 1e-8, outputs every 60 s, the
  dispersions of ``benchmarks/montecarlo.py``; npz and figures; no flags (the command's defaults: one CPU device
  per usable core, the default stepping). The cold and warm runs must write identical npz files (checked).
- ``tune``: the tuning example (``examples/seed_tuning.toml``, 100 Adam steps over 3000 s), the tuned TOML.
- scipy: ``benchmarks/montecarlo.py``'s baseline, ``solve_ivp`` (RK45) of the plain-numpy vector field on the same
  drawn samples, one at a time, final state only: ``--scipy-samples`` of them timed, the per-sample time multiplied
  by the campaign's sample count (said so in the table).

Usage (from the repository root)::

    python benchmarks/commands.py                      # 1e3 and 1e4 samples, ~4 min on 2 cores
    python benchmarks/commands.py --mc-samples 1000 65536

Results: ``benchmarks/results/commands.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def timed(argv: list[str], cwd: str, cache: str) -> float:
    env = {**os.environ, "FORMATION_JAX_CACHE_DIR": cache}
    env.pop("XLA_FLAGS", None)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed:\n{r.stderr[-2000:]}")
    return wall


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def import_floor(repeats: int) -> float:
    with tempfile.TemporaryDirectory() as d:
        return statistics.median(timed(["-c", "import jax, formation_jax, matplotlib.pyplot"], d, "off")
                                 for _ in range(repeats))


def simulate_rows() -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as d:
        cache = os.path.join(d, "cache")
        argv = ["-m", "formation_jax", "simulate", "--out", "trajectory.csv"]
        cold = timed(argv, d, cache)
        first = digest(Path(d) / "trajectory.csv")
        warm = statistics.median(timed(argv, d, cache) for _ in range(3))
        assert digest(Path(d) / "trajectory.csv") == first, "warm run wrote another CSV"
        none = timed(argv + ["--no-cache"], d, "off")
        rows.append({"command": "simulate (seed scenario, CSV + 3 figures)", "cold_s": cold, "warm_s": warm,
                     "no_cache_s": none})
    return rows


def tune_rows() -> list[dict]:
    """``formation-jax tune`` of the tuning example (100 Adam steps over 3000 s): cold, warm, no cache. It keeps
    equinox's raising checks, so only its compilation is cached (not its traced programs)."""
    example = str(HERE.parent / "examples" / "seed_tuning.toml")
    with tempfile.TemporaryDirectory() as d:
        cache = os.path.join(d, "cache")
        argv = ["-m", "formation_jax", "tune", example, "--out", "tuned.toml", "--no-progress"]
        cold = timed(argv, d, cache)
        first = digest(Path(d) / "tuned.toml")
        warm = timed(argv, d, cache)
        assert digest(Path(d) / "tuned.toml") == first, "warm run wrote other gains"
        none = timed(argv + ["--no-cache"], d, "off")
    return [{"command": "tune (tuning example, 100 steps)", "cold_s": cold, "warm_s": warm, "no_cache_s": none}]


def montecarlo_rows(samples: list[int], scipy_us: float, cold_repeats: int = 1) -> list[dict]:
    import tomllib
    from importlib import resources

    from montecarlo import DISPERSION

    from formation_jax._io.toml_writer import dumps

    data = tomllib.loads(resources.files("formation_jax").joinpath("data", "seed_scenario.toml").read_text())
    data["perturbations"].update(j2=True, drag=True)
    data["simulation"].update(duration_s=7500.0, output_step_s=60.0, rtol=1e-8, atol=1e-8)
    data["montecarlo"] = {"samples": 1000, "seed": 0, "dispersion": DISPERSION}
    rows = []
    for n in samples:
        with tempfile.TemporaryDirectory() as d:
            (Path(d) / "mc.toml").write_text(dumps(data))
            cache = os.path.join(d, "cache")
            argv = ["-m", "formation_jax", "montecarlo", "mc.toml", "--out", "mc.npz", "--samples", str(n),
                    "--no-progress"]
            colds = [timed(argv, d, cache)]
            first = digest(Path(d) / "mc.npz")
            same = True
            for _ in range(cold_repeats - 1):  # an empty cache each time
                shutil.rmtree(cache)
                colds.append(timed(argv, d, cache))
                same = same and digest(Path(d) / "mc.npz") == first
            cold = statistics.median(colds)
            warms = []
            for _ in range(3):  # the median of three warm runs: this machine's wall times vary by 10 to 20 %
                warms.append(timed(argv, d, cache))
                same = same and digest(Path(d) / "mc.npz") == first
            warm = statistics.median(warms)
            scipy_s = scipy_us * 1e-6 * n
            rows.append({"command": f"montecarlo {n} samples (npz + figures)", "cold_s": cold, "cold_runs_s": colds,
                         "warm_s": warm, "warm_runs_s": warms,
                         "identical_files": same, "scipy_s_extrapolated": scipy_s,
                         "speedup_cold": scipy_s / cold, "speedup_warm": scipy_s / warm})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mc-samples", type=int, nargs="*", default=[1000, 10000])
    ap.add_argument("--scipy-samples", type=int, default=30)
    ap.add_argument("--cold-repeats", type=int, default=1,
                    help="Monte Carlo cold runs per sample count (the median is reported; each with an empty cache)")
    ap.add_argument("--out", default=str(HERE / "results" / "commands.json"))
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    from _common import write_results
    from montecarlo import machine_info, scipy_baseline

    info = machine_info()
    floor = import_floor(3)
    sim = simulate_rows() + tune_rows()
    base = scipy_baseline(args.scipy_samples, {"duration_s": 7500.0, "rtol": 1e-8, "output_step_s": 60.0})
    base.pop("_final_position", None)
    mc = montecarlo_rows(args.mc_samples, base["us_per_sample"], args.cold_repeats)

    lines = [f"import floor (python -c 'import jax, formation_jax, matplotlib.pyplot'): {floor:.2f} s", "",
             f"{'command':<46} {'cold [s]':>9} {'warm [s]':>9} {'warm - floor':>12} {'no cache [s]':>12}"]
    for r in sim:
        lines.append(f"{r['command']:<46} {r['cold_s']:>9.2f} {r['warm_s']:>9.2f} {r['warm_s'] - floor:>12.2f} "
                     f"{r['no_cache_s']:>12.2f}")
    lines += ["", f"scipy solve_ivp RK45, one sample at a time: {base['us_per_sample'] / 1e3:.1f} ms per sample "
                  f"(median of {args.scipy_samples} samples timed; totals below extrapolated)", "",
              f"{'command':<46} {'cold [s]':>9} {'warm [s]':>9} {'scipy [s]':>10} {'x cold':>7} {'x warm':>7} "
              f"{'same file':>9}"]
    for r in mc:
        lines.append(f"{r['command']:<46} {r['cold_s']:>9.2f} {r['warm_s']:>9.2f} {r['scipy_s_extrapolated']:>10.1f} "
                     f"{r['speedup_cold']:>7.0f} {r['speedup_warm']:>7.0f} {str(r['identical_files']):>9}")
    print("\n".join(lines))
    write_results(args.out, {"machine": info, "import_floor_s": floor, "simulate_and_tune": sim, "scipy": base,
                             "montecarlo": mc, "table": lines})
    return 0


if __name__ == "__main__":
    sys.exit(main())
