"""Swarms: what one orbit of the seed scenario costs per follower with the continuous-time closest approach of every
follower pair (issue 30, item 3), from 1 to 1024 followers, and whether that closest approach is exact.

The scenario is the built-in seed scenario (seed 002 Sec. 4: e = 0.2, 250 km perigee, J2 and drag on the
followers), one orbit (7500 s), outputs every 60 s, rtol = atol = 1e-10, with n followers at uniform random
positions within +-2 km of the leader per axis and normal random velocities (0.5 m/s per axis; seed 0): followers
that drift past each other, a few pairs within metres. Each size is solved by ``fj.simulate`` (its jitted program:
the first call compiles, the later ones are warm), all sizes in one process, their warm calls interleaved
(``--repeats`` rounds, the minimum kept: the machine's other load only ever adds time).

Columns: *compile s* (first call minus the warm one), *warm ms* (wall, minimum; the median in the JSON), *us/follower*
and its ratio to 16 followers', the process CPU time per follower, solver steps. The same for the all-pairs search
(``closest_approach.wrap(..., screen=False)``: every follower pair searched in every step where one needs it, the
same per-pair search) up to ``--all-pairs-max`` followers, and with ``--baseline COMMIT`` for that commit's
``closest_approach.py`` (the code before the screening; loaded into the package in a child process).

Exactness: the closest follower pair of each swarm against a brute force over a 0.5 s output grid of the same solve
(every pair's positions there, the states saved alone: ``SaveAt(ts, fn)``); the continuous minimum must be at or
below the grid's, and within 1 mm of it. Up to ``--grid-max`` followers every pair is checked (never above its grid
minimum); above, the ten closest pairs.

Monte Carlo: ``fj.monte_carlo`` of the seed scenario (one follower; the dispersions of ``benchmarks/montecarlo.py``)
with ``--mc-samples`` samples in one chunk, shared and independent stepping, warm time per sample (its rtol 1e-10).

Usage (from the repository root)::

    python benchmarks/swarm.py --quick                    # 1, 16, 64 followers: a few minutes
    python benchmarks/swarm.py                            # 1, 16, 64, 256, 1024: ~20 min on 2 cores
    python benchmarks/swarm.py --baseline 7c22204         # also the code before the screening

Results: ``benchmarks/results/swarm.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from _common import git_commit, package_version, usable_cpu_count, write_results  # noqa: E402

DEFAULT_SIZES = (1, 16, 64, 256, 1024)
DEFAULT_OUT = HERE / "results" / "swarm.json"
BOX_M = 2000.0
SPEED_M_S = 0.5
GRID_S = 0.5
DISPERSION = {"position_m": [1.0, 1.0, 1.0], "velocity_m_s": [1e-3, 1e-3, 1e-3], "attitude_rad": 0.01,
              "angular_velocity_rad_s": 1e-4, "drag_coefficient": 0.2, "mass_fraction": 0.01, "inertia_fraction": 0.01}
"""The Monte Carlo dispersions of ``benchmarks/montecarlo.py``."""


# ----------------------------------------------------------------------------------------------
# In the child process


def swarm(n: int, seed: int = 0, duration: float | None = None, step: float | None = None):
    """The seed scenario with n followers at random positions (+-BOX_M per axis) and velocities (SPEED_M_S)."""
    import tomllib

    import numpy as np

    import formation_jax as fj

    data = tomllib.loads((ROOT / "formation_jax" / "data" / "seed_scenario.toml").read_text())
    rng = np.random.default_rng(seed)
    p = rng.uniform(-BOX_M, BOX_M, (n, 3))
    v = rng.normal(0.0, SPEED_M_S, (n, 3))
    data["followers"] = [{"initial": {"position_m": list(a), "velocity_m_s": list(b)}}
                         for a, b in zip(p, v, strict=True)]
    if duration is not None:
        data["simulation"]["duration_s"] = duration
    if step is not None:
        data["simulation"]["output_step_s"] = step
    return fj.scenario_from_dict(data)


def use_baseline(commit: str) -> None:
    """Replace the package's closest_approach module by ``commit``'s (the names the solve looks up at trace
    time, and integrate's imported ``wrap``)."""
    import formation_jax._solve.closest_approach as ca
    import formation_jax._solve.integrate as integrate

    src = subprocess.run(["git", "show", f"{commit}:formation_jax/_solve/closest_approach.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    exec(compile(src, ca.__file__, "exec"), ca.__dict__)
    integrate.wrap = ca.wrap


def use_all_pairs() -> None:
    """The all-pairs search: ``wrap(..., screen=False)`` wherever the solve wraps its solver."""
    import functools

    import formation_jax._solve.closest_approach as ca
    import formation_jax._solve.integrate as integrate

    integrate.wrap = functools.partial(ca.wrap, screen=False)


def grid_check(sc, minima, n_check: int | None):
    """The continuous minima (n, n) against the brute force over a 0.5 s output grid of the same solve (its step
    sequence does not depend on the outputs): the closest pair, and every pair (``n_check`` None) or the
    ``n_check`` closest."""
    import diffrax
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    from formation_jax._models.params import model_params
    from formation_jax._models.relative.dynamics import formation_vector_field, initial_state
    from formation_jax._solve.ode import solve_ode

    n = sc.followers.count
    T = float(sc.simulation.duration_s)
    ts = jnp.arange(0.0, T + 1e-9, GRID_S)

    @eqx.filter_jit
    def positions(sc):
        prm = model_params(sc)
        sol = solve_ode(formation_vector_field, initial_state(sc, prm), (prm, sc.control), t1=sc.simulation.duration_s,
                        saveat=diffrax.SaveAt(ts=ts, fn=lambda t, y, args: y.p), rtol=sc.simulation.rtol,
                        atol=sc.simulation.atol, max_steps=sc.simulation.max_steps)
        return sol.ys

    p = np.asarray(positions(sc))  # (T, n, 3)
    d = np.asarray(minima)
    iu = np.triu_indices(n, 1)
    cont = d[iu]
    if n_check is None:
        pairs = np.arange(len(cont))
    else:
        pairs = np.argsort(cont)[:n_check]
    a, b = iu[0][pairs], iu[1][pairs]
    grid = np.full(len(pairs), np.inf)
    for lo in range(0, len(pairs), 4096):
        sl = slice(lo, lo + 4096)
        dist = np.linalg.norm(p[:, a[sl]] - p[:, b[sl]], axis=-1)
        grid[sl] = dist.min(axis=0)
    gap = grid - cont[pairs]
    k = int(np.argmin(cont[pairs]))
    return {"pairs_checked": int(len(pairs)), "closest_pair": [int(a[k]), int(b[k])],
            "closest_m": float(cont[pairs][k]), "closest_grid_m": float(grid[k]), "closest_gap_m": float(gap[k]),
            "min_gap_m": float(gap.min()), "grid_closest_m": float(grid.min()),
            "ok": bool(gap.min() >= -1e-9 and 0.0 <= gap[k] + 1e-9 and gap[k] <= 1e-3)}


def child(cfg: dict) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import formation_jax as fj

    if cfg["variant"] == "baseline":
        use_baseline(cfg["commit"])
    elif cfg["variant"] == "all-pairs":
        use_all_pairs()
    out = {"variant": cfg["variant"], "sizes": {}}
    if cfg.get("mc_samples"):
        return monte_carlo(cfg)
    scs = {n: swarm(n) for n in cfg["sizes"]}
    runs = {}
    for n, sc in scs.items():
        t0 = time.perf_counter()
        tr = jax.block_until_ready(fj.simulate(sc))
        first = time.perf_counter() - t0
        runs[n] = tr
        out["sizes"][n] = {"first_call_s": first, "steps": int(tr.stats["num_steps"]),
                           "accepted_steps": int(tr.stats["num_accepted_steps"]), "walls": [], "cpus": []}
        print(f"  {cfg['variant']}: {n} followers compiled and solved in {first:.1f} s", file=sys.stderr, flush=True)
    for _ in range(cfg["repeats"]):
        for n, sc in scs.items():
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(fj.simulate(sc))
            out["sizes"][n]["walls"].append(time.perf_counter() - t0)
            out["sizes"][n]["cpus"].append(time.process_time() - c0)
    for n, r in out["sizes"].items():
        w = sorted(r["walls"])
        r.update(wall_min_s=w[0], wall_median_s=w[len(w) // 2], cpu_min_s=min(r["cpus"]),
                 compile_s=r["first_call_s"] - w[0])
        if n > 1 and cfg.get("grid"):
            print(f"  {cfg['variant']}: {n} followers against the 0.5 s grid ...", file=sys.stderr, flush=True)
            r["grid"] = grid_check(scs[n], runs[n].min_follower_separation_m,
                                   None if n <= cfg["grid_max"] else 10)
    return out


def monte_carlo(cfg: dict) -> dict:
    import formation_jax as fj

    sc = fj.scenario_from_dict({
        **__import__("tomllib").loads((ROOT / "formation_jax" / "data" / "seed_scenario.toml").read_text()),
        "montecarlo": {"samples": cfg["mc_samples"], "seed": 0,
                       "dispersion": DISPERSION}})
    S = cfg["mc_samples"]
    out = {"variant": cfg["variant"], "monte_carlo": {}}
    for stepping in ("shared", "independent"):
        kw = dict(samples=S, chunk=S, progress=False, stepping=stepping)
        t0 = time.perf_counter()
        fj.monte_carlo(sc, **kw)
        first = time.perf_counter() - t0
        walls = []
        for _ in range(cfg["repeats"]):
            t0 = time.perf_counter()
            fj.monte_carlo(sc, **kw)
            walls.append(time.perf_counter() - t0)
        out["monte_carlo"][stepping] = {"samples": S, "first_call_s": first, "wall_min_s": min(walls),
                                        "us_per_sample": min(walls) / S * 1e6}
        print(f"  {cfg['variant']}: Monte Carlo {stepping} {min(walls) / S * 1e6:.1f} us/sample", file=sys.stderr,
              flush=True)
    return out


# ----------------------------------------------------------------------------------------------
# In the parent process


def run_child(cfg: dict, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(cfg)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"variant": cfg["variant"], "error": f"timeout after {timeout:.0f} s"}
    sys.stderr.write(res.stderr[-4000:] if res.returncode else "")
    if res.returncode != 0:
        return {"variant": cfg["variant"], "error": res.stderr[-2000:]}
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["sizes"] = {int(k): v for k, v in out.get("sizes", {}).items()}
    return out


def machine_info() -> dict:
    model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": model or platform.processor(), "cpu_count": os.cpu_count(), "usable_cpu_count": usable_cpu_count(),
            "platform": platform.platform(), "python": platform.python_version(),
            "versions": {p: package_version(p) for p in ("jax", "jaxlib", "diffrax", "equinox", "numpy")},
            "load_average_1_5_15": list(os.getloadavg()), "git_commit": git_commit()}


def table(results: list[dict]) -> list[str]:
    lines = []
    head = (f"{'variant':<10} {'followers':>9} {'steps':>6} {'compile s':>9} {'warm ms':>10} {'us/follower':>11} "
            f"{'x 16':>6} {'cpu us/f':>9} {'closest m':>10} {'grid m':>10} {'gap mm':>8} {'exact':>6}")
    lines += [head, "-" * len(head)]
    for res in results:
        if "error" in res:
            lines.append(f"{res['variant']:<10} error: {res['error'].strip().splitlines()[-1][:80]}")
            continue
        sizes = res.get("sizes", {})
        ref = sizes.get(16)
        for n, r in sizes.items():
            per = r["wall_min_s"] / n * 1e6
            ratio = f"{per / (ref['wall_min_s'] / 16 * 1e6):.2f}" if ref else "-"
            g = r.get("grid")
            grid = (f"{g['closest_m']:>10.4f} {g['closest_grid_m']:>10.4f} {g['closest_gap_m'] * 1e3:>8.3f} "
                    f"{'yes' if g['ok'] else 'NO':>6}") if g else f"{'':>10} {'':>10} {'':>8} {'':>6}"
            lines.append(f"{res['variant']:<10} {n:>9} {r['steps']:>6} {r['compile_s']:>9.1f} "
                         f"{r['wall_min_s'] * 1e3:>10.1f} {per:>11.0f} {ratio:>6} {r['cpu_min_s'] / n * 1e6:>9.0f} "
                         + grid)
        for stepping, m in res.get("monte_carlo", {}).items():
            lines.append(f"{res['variant']:<10} Monte Carlo {stepping}, {m['samples']} samples: "
                         f"{m['us_per_sample']:.1f} us/sample (warm, one chunk)")
    return lines


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default=None, help="follower counts, comma-separated (default 1,16,64,256,1024)")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved warm rounds (minimum kept; default 3)")
    ap.add_argument("--all-pairs-max", type=int, default=256,
                    help="largest swarm also solved by the all-pairs search (default 256; 0: none)")
    ap.add_argument("--baseline", default=None, help="a commit whose closest_approach.py to time too (sizes up to "
                                                     "--all-pairs-max)")
    ap.add_argument("--grid-max", type=int, default=256,
                    help="largest swarm whose every pair is checked against the grid (default 256)")
    ap.add_argument("--mc-samples", type=int, default=512, help="Monte Carlo samples (default 512; 0: skip)")
    ap.add_argument("--timeout", type=float, default=5400.0, help="per-child timeout [s]")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON results (default {DEFAULT_OUT})")
    ap.add_argument("--quick", action="store_true", help="1, 16, 64 followers, 2 rounds, 128 Monte Carlo samples")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.quick:
        args.sizes = args.sizes or "1,16,64"
        args.repeats = min(args.repeats, 2)
        args.mc_samples = min(args.mc_samples, 128)
    args.size_list = [int(s) for s in (args.sizes or ",".join(map(str, DEFAULT_SIZES))).split(",") if s.strip()]
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(json.loads(args.child))))
        return 0
    info = machine_info()
    print(f"{info['cpu']}, {info['usable_cpu_count']} usable CPUs, load average {info['load_average_1_5_15'][0]:.2f}",
          flush=True)
    small = [n for n in args.size_list if n <= args.all_pairs_max]
    configs = [{"variant": "screened", "sizes": args.size_list, "repeats": args.repeats, "grid": True,
                "grid_max": args.grid_max}]
    if small and args.all_pairs_max > 0:
        configs.append({"variant": "all-pairs", "sizes": small, "repeats": args.repeats})
    if args.baseline and small:
        configs.append({"variant": "baseline", "commit": args.baseline, "sizes": small, "repeats": args.repeats})
    if args.mc_samples:
        configs.append({"variant": "screened", "mc_samples": args.mc_samples, "repeats": args.repeats})
        if args.baseline:
            configs.append({"variant": "baseline", "commit": args.baseline, "mc_samples": args.mc_samples,
                            "repeats": args.repeats})
    results = []
    for cfg in configs:
        what = f"Monte Carlo, {cfg['mc_samples']} samples" if cfg.get("mc_samples") else f"sizes {cfg['sizes']}"
        print(f"{cfg['variant']}: {what} ...", flush=True)
        results.append(run_child(cfg, args.timeout))
    lines = table(results)
    print()
    print("\n".join(lines))
    settings = {"scenario": "built-in seed_scenario.toml, n followers", "box_m": BOX_M, "speed_m_s": SPEED_M_S,
                "seed": 0, "duration_s": 7500.0, "output_step_s": 60.0, "rtol": 1e-10, "grid_s": GRID_S,
                "sizes": args.size_list, "repeats": args.repeats, "baseline": args.baseline}
    write_results(args.out, {"benchmark": "formation_jax swarms (benchmarks/swarm.py)",
                             "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if argv is None else argv,
                             "machine": info, "settings": settings, "results": results, "table": lines})
    bad = any("error" in r or not all(s.get("grid", {}).get("ok", True) for s in r.get("sizes", {}).values())
              for r in results)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
