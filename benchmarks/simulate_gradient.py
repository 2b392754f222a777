"""Reverse-mode gradients of a whole trajectory: ``fj.simulate`` with ``diffrax.RecursiveCheckpointAdjoint`` (its
default) against ``fj.DiscreteAdjoint``, to decide which should be the default.

For each scenario it jit-compiles ``jax.grad`` of a smooth functional of every output (positions, velocities,
attitudes through R(q), rates, the leader's anomaly and rate) with respect to every floating-point leaf, and
measures: the first call (tracing, compilation and one run), the steady-state time of a gradient and of the forward
simulation alone (medians of alternating blocks), their ratio (gradient cost in forward simulations), XLA's
temporary memory of each compiled program, and the largest difference between the two gradients relative to each
leaf's own (leaves whose gradient is below 1e-6 of the largest are compared with that floor).

Scenarios: the built-in seed scenario (one follower, 7500 s, rtol 1e-10, J2 and drag) and a tumbling two-follower
one (600 s at rtol 1e-10, the one ``tests/test_adjoint.py`` checks); ``--duration`` shortens the seed scenario.

Usage (from the repository root)::

    python benchmarks/simulate_gradient.py            # both scenarios, about 2 minutes on 2 cores
    python benchmarks/simulate_gradient.py --quick    # the seed scenario over 1500 s only

Results go to ``benchmarks/results/simulate_gradient.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import formation_jax as fj  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import git_commit, package_version, usable_cpu_count  # noqa: E402

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "simulate_gradient.json"
TUMBLING = Path(__file__).resolve().parent.parent / "examples" / "tumbling_pair.toml"
ADJOINTS = {"RecursiveCheckpointAdjoint": diffrax.RecursiveCheckpointAdjoint(), "DiscreteAdjoint": fj.DiscreteAdjoint()}


def functional(tr):
    R = fj.quaternion.quat_to_matrix(tr.q)
    return (jnp.sum(tr.p * jnp.array([0.3, -0.2, 0.5])) + 40.0 * jnp.sum(tr.v) + 50.0 * jnp.sum(tr.w)
            + 0.1 * jnp.sum(R * jnp.arange(9.0).reshape(3, 3)) + jnp.sum(tr.nu) + jnp.sum(tr.w_l))


def median_time(f, x, n):
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def measure(name: str, sc: fj.Scenario, repeats: int) -> list[dict]:
    params, static = eqx.partition(sc, eqx.is_inexact_array)
    forward = jax.jit(lambda p: functional(fj.simulate(eqx.combine(p, static))))
    jax.block_until_ready(forward(params))
    rows, grads = [], {}
    for label, adjoint in ADJOINTS.items():
        grad = jax.jit(jax.grad(lambda p, a=adjoint: functional(fj.simulate(eqx.combine(p, static), adjoint=a))))
        t0 = time.perf_counter()
        lowered = grad.lower(params)
        compiled = lowered.compile()
        compile_s = time.perf_counter() - t0
        grads[label] = jax.block_until_ready(compiled(params))
        mem = compiled.memory_analysis()
        t_grad, t_fwd = [], []
        for _ in range(3):  # alternating blocks: the machine may be shared
            t_grad.append(median_time(compiled, params, repeats))
            t_fwd.append(median_time(forward, params, repeats))
        g, f = statistics.median(t_grad), statistics.median(t_fwd)
        rows.append({"scenario": name, "adjoint": label, "compile_s": compile_s, "gradient_ms": 1e3 * g,
                     "forward_ms": 1e3 * f, "forward_simulations": g / f,
                     "temp_mib": None if mem is None else mem.temp_size_in_bytes / 2**20})
    ref, got = grads["RecursiveCheckpointAdjoint"], grads["DiscreteAdjoint"]
    scale = max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(ref))
    worst = 0.0
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.size:
            worst = max(worst, float(np.max(np.abs(a - b))) / max(float(np.max(np.abs(a))), 1e-6 * scale))
    for r in rows:
        r["max_rel_diff_vs_recursive"] = worst
        r["steps"] = int(fj.simulate(sc).stats["num_steps"])
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=None, help="seed scenario duration in s (default 7500)")
    ap.add_argument("--repeats", type=int, default=5, help="calls per timing block (default 5)")
    ap.add_argument("--quick", action="store_true", help="the seed scenario over 1500 s only")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON results (default {DEFAULT_OUT})")
    args = ap.parse_args(argv)
    seed = fj.load_scenario()
    duration = args.duration if args.duration is not None else (1500.0 if args.quick else None)
    if duration is not None:
        seed = eqx.tree_at(lambda s: s.simulation.duration_s, seed, jnp.asarray(duration))
    cases = [("seed", seed)] + ([] if args.quick else [("tumbling", fj.load_scenario(TUMBLING))])
    rows = [r for name, sc in cases for r in measure(name, sc, args.repeats)]
    head = (f"{'scenario':<9} {'adjoint':<27} {'steps':>6} {'compile s':>9} {'forward ms':>10} {'gradient ms':>11} "
            f"{'x forward':>9} {'temp MiB':>8} {'max rel diff':>12}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['scenario']:<9} {r['adjoint']:<27} {r['steps']:>6} {r['compile_s']:>9.1f} {r['forward_ms']:>10.2f} "
              f"{r['gradient_ms']:>11.2f} {r['forward_simulations']:>9.2f} "
              f"{(r['temp_mib'] or float('nan')):>8.2f} {r['max_rel_diff_vs_recursive']:>12.1e}")
    machine = {"cpu": platform.processor() or platform.machine(), "usable_cpus": usable_cpu_count(),
               "jax": package_version("jax"), "diffrax": package_version("diffrax"), "commit": git_commit()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"machine": machine, "rows": rows}, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
