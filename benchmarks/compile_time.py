"""Trace and compile time of the package's programs: what every new process pays before the first result (and what
the persistent compilation cache saves: the compile column; tracing is paid again in every process).

Each program is lowered (``jax.jit(...).lower``: tracing to StableHLO) and compiled (``.compile()``: XLA) once, in a
fresh subprocess per program (so no program reuses another's traces), and then run once (steady state, compiled).

Programs, on the built-in seed scenario shortened to 3000 s (the tuning example for the controller programs):

- ``simulate``: ``fj.simulate`` of each model (relative, relative-eci, absolute form 1);
- ``gradient``: ``jax.grad`` of a trajectory functional through ``fj.simulate`` with diffrax's
  ``RecursiveCheckpointAdjoint`` and with ``fj.DiscreteAdjoint``;
- ``stm``: ``fj.state_transition_matrix`` (forward mode, 6 tangents);
- ``tracking cost gradient``: the gradient ``fj.tune`` takes at each step (``DiscreteAdjoint``, the gains);
- ``monte carlo chunk``: one 512-sample chunk of ``fj.monte_carlo`` (its default stepping, one device).

Usage (from the repository root)::

    python benchmarks/compile_time.py              # ~3 min on 2 cores

Results: ``benchmarks/results/compile_time.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
EXAMPLE = ROOT / "examples" / "seed_tuning.toml"
PROGRAMS = ["simulate relative", "simulate relative-eci", "simulate absolute", "gradient RecursiveCheckpoint",
            "gradient DiscreteAdjoint", "stm", "tracking cost gradient", "monte carlo chunk"]


def child(name: str) -> dict:
    import dataclasses

    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import formation_jax as fj

    sc = fj.load_scenario()
    sc = eqx.tree_at(lambda s: s.simulation, sc, dataclasses.replace(
        sc.simulation, duration_s=jnp.asarray(3000.0), num_outputs=51))

    def functional(tr):
        return jnp.sum(tr.p ** 2) + jnp.sum(tr.w)

    if name.startswith("simulate"):
        model = name.split()[1]
        s = eqx.tree_at(lambda s: s.simulation, sc, dataclasses.replace(sc.simulation, model=model))
        fn, args = (lambda s: fj.simulate(s).p), (s,)
    elif name.startswith("gradient"):
        adj = diffrax.RecursiveCheckpointAdjoint() if "Recursive" in name else fj.DiscreteAdjoint()
        fn = jax.grad(lambda p: functional(fj.simulate(eqx.tree_at(lambda s: s.followers.position_m, sc, p),
                                                       adjoint=adj)))
        args = (sc.followers.position_m,)
    elif name == "stm":
        fn, args = fj.state_transition_matrix, (sc,)
    elif name == "tracking cost gradient":
        tsc = fj.load_scenario(EXAMPLE)
        fn = jax.grad(lambda kp: fj.tracking_cost(eqx.tree_at(lambda s: s.control.kp, tsc, kp)))
        args = (tsc.control.kp,)
    elif name == "monte carlo chunk":
        s = fj.scenario_from_dict({"simulation": {"duration_s": 3000.0, "rtol": 1e-8, "atol": 1e-8},
                                   "followers": [{}], "montecarlo": {"samples": 512, "dispersion": {
                                       "position_m": [1.0, 1.0, 1.0]}}})
        t0 = time.perf_counter()
        fj.monte_carlo(s, chunk=512, progress=False, devices=jax.devices()[:1])
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        fj.monte_carlo(s, chunk=512, progress=False, devices=jax.devices()[:1])
        run = time.perf_counter() - t0
        return {"program": name, "trace_s": None, "compile_s": None, "first_call_s": first, "run_s": run}
    else:
        raise ValueError(name)

    jitted = eqx.filter_jit(fn)
    t0 = time.perf_counter()
    lowered = jitted.lower(*args)
    trace = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiled = lowered.compile()
    comp = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    run = time.perf_counter() - t0
    return {"program": name, "trace_s": trace, "compile_s": comp, "first_call_s": trace + comp + run, "run_s": run}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(HERE / "results" / "compile_time.json"))
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(args.child)))
        return 0
    rows = []
    env = {**os.environ, "FORMATION_JAX_CACHE_DIR": "off"}
    for name in PROGRAMS:
        r = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True, text=True, env=env)
        if r.returncode != 0:
            raise RuntimeError(f"{name}: {r.stderr[-2000:]}")
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    f = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
    lines = [f"{'program':<30} {'trace [s]':>10} {'compile [s]':>12} {'first call [s]':>15} {'run [s]':>9}"]
    for r in rows:
        lines.append(f"{r['program']:<30} {f(r['trace_s']):>10} {f(r['compile_s']):>12} {f(r['first_call_s']):>15} "
                     f"{r['run_s']:>9.3f}")
    print("\n".join(lines))
    sys.path.insert(0, str(HERE))
    from _common import write_results
    from montecarlo import machine_info

    write_results(args.out, {"machine": machine_info(), "rows": rows, "table": lines})
    return 0


if __name__ == "__main__":
    sys.exit(main())
