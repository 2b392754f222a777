"""Gradients of a whole trajectory over long horizons: ``fj.DiscreteAdjoint()`` (segmented) against
``diffrax.RecursiveCheckpointAdjoint()`` and the fixed-buffer ``fj.DiscreteAdjoint(max_steps=N)``.

For the built-in seed scenario (one follower, J2 and drag, rtol = atol = 1e-10) over ``--orbits`` orbits of the
leader (period 2 pi sqrt(a^3 / mu), 7505 s), and the tumbling two-follower scenario (``examples/tumbling_pair.toml``)
over ``--tumbling`` seconds, it differentiates the smooth functional

    J = sum over outputs and followers of |p|^2 + (1000 s)^2 |v|^2

of ``fj.simulate(sc, adjoint=...)`` with ``jax.grad`` with respect to every floating-point leaf of the scenario
(``eqx.partition(sc, eqx.is_inexact_array)``; the horizon and the output step included). The output count is
static (``simulation.num_outputs``, fixed when the scenario is built: 126 for the seed, 14 for the tumbling pair),
so the output step is scaled with the horizon: the same number of outputs, spread over the whole horizon (the
largest step whose last output is not past ``duration_s``).

Adjoints: ``diffrax.RecursiveCheckpointAdjoint()`` (``simulate``'s default), ``fj.DiscreteAdjoint()`` (the
segmented default, segments of 512 steps), the same with ``segment_steps`` from ``--segment-steps`` (128 and 2048),
and ``fj.DiscreteAdjoint(max_steps=N)``, the old single-buffer mode, with N the smallest power of two above the
solve's step count (sized by hand, as a user of that mode had to).

Per case: the solve's steps (accepted + rejected); the forward simulation (``jax.jit`` of J through
``fj.simulate``, no gradient) and the gradient, both warm, each the minimum over ``--blocks`` alternating blocks of
``--repeats`` calls (the machine may be shared), and their ratio; the compile time of the gradient (lower +
compile; the horizon and the output step are array leaves, so one program serves every horizon of a scenario and
is compiled once, except ``max_steps=N``, whose N changes); XLA's ``memory_analysis()`` of the compiled gradient
(temporary + argument + output bytes: the peak estimate); in a fresh subprocess per case (``--rss``), the peak RSS
after compiling and running the gradient once minus the RSS after importing and running the forward simulation
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``, ``VmRSS``; XLA's compilation included), and the peak of a second,
warm run of the gradient alone (the peak reset before it, ``/proc/self/clear_refs``) minus the RSS before it; and the
largest difference of the gradient from ``RecursiveCheckpointAdjoint``'s, per leaf relative to that leaf's largest
entry, leaves whose gradient is below 1e-6 of the largest compared with that floor (as ``tests/test_adjoint.py``
does).

``--forward-mode`` also compares every gradient with ``jax.jacfwd`` through ``diffrax.ForwardMode()`` (the
reference of ``tests/test_adjoint.py``; compiled once per scenario).

``--dt0`` passes an initial step to every solve (default: each solve's own, which for every solve of the package is
diffrax's: 0.01 s, its PID controller's fallback for the wrapped term ``diffeqsolve`` hands it). A solve whose first
step differs takes another step sequence, and its gradient differs at the level of the gradient's own
discretisation error (8e-6 relative on the seed scenario's true anomaly over one orbit): that is how the segmented
mode differed before it took diffrax's first step too.

Usage (from the repository root)::

    python benchmarks/adjoint_horizon.py --quick                   # seed scenario, 1 orbit, 3 adjoints: ~4 min
    python benchmarks/adjoint_horizon.py --orbits 1 10             # ~8 min on 2 shared cores
    python benchmarks/adjoint_horizon.py --forward-mode            # 1, 10, 40 orbits, the tumbling pair: ~25 min
    python benchmarks/adjoint_horizon.py --orbits 40 --segment-steps --tumbling 0 --rss none --blocks 6  # timings

Results go to ``benchmarks/results/adjoint_horizon.json`` (``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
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
from formation_jax._constants import MU_EARTH  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import git_commit, package_version, usable_cpu_count, write_results  # noqa: E402

HERE = Path(__file__).resolve().parent
DEFAULT_OUT = HERE / "results" / "adjoint_horizon.json"
TUMBLING = HERE.parent / "examples" / "tumbling_pair.toml"
VELOCITY_SCALE_S = 1000.0  # v in m/s times 1000 s: the same order as p in m (the orbit rate is 8e-4 rad/s)


# ----------------------------------------------------------------------------------------------------------------
# scenarios, functional, adjoints


def period_s(sc: fj.Scenario) -> float:
    """The leader's Keplerian period."""
    a = float(sc.orbit.semi_major_axis_m)
    return 2.0 * math.pi * math.sqrt(a**3 / MU_EARTH)


def with_horizon(sc: fj.Scenario, duration: float) -> fj.Scenario:
    """``sc`` over ``duration`` seconds with its (static) number of outputs spread over the whole horizon."""
    n = sc.simulation.num_outputs
    step = duration / (n - 1)
    while step * (n - 1) > duration:  # the last output not past t1
        step = float(np.nextafter(step, 0.0))
    return eqx.tree_at(lambda s: (s.simulation.duration_s, s.simulation.output_step_s), sc,
                       (jnp.asarray(duration), jnp.asarray(step)))


def build_scenario(name: str, horizon: float) -> fj.Scenario:
    """``("seed", orbits)`` or ``("tumbling", seconds)``."""
    if name == "seed":
        sc = fj.load_scenario()
        return with_horizon(sc, horizon * period_s(sc))
    return with_horizon(fj.load_scenario(TUMBLING), horizon)


def functional(tr) -> jax.Array:
    return jnp.sum(tr.p**2) + VELOCITY_SCALE_S**2 * jnp.sum(tr.v**2)


def make_adjoint(spec: dict):
    if spec["kind"] == "recursive":
        return diffrax.RecursiveCheckpointAdjoint()
    if spec["kind"] == "segmented":
        return fj.DiscreteAdjoint(segment_steps=spec["segment_steps"])
    return fj.DiscreteAdjoint(max_steps=spec["max_steps"])


def adjoint_label(spec: dict) -> str:
    if spec["kind"] == "recursive":
        return "RecursiveCheckpointAdjoint()"
    if spec["kind"] == "segmented":
        return ("DiscreteAdjoint()" if spec["segment_steps"] == 512
                else f"DiscreteAdjoint(segment_steps={spec['segment_steps']})")
    return f"DiscreteAdjoint(max_steps={spec['max_steps']})"


def programs(sc: fj.Scenario, spec: dict | None, dt0: float | None = None):
    """The scenario's differentiated leaves and the jitted forward J and (for ``spec``) gradient of J."""
    params, static = eqx.partition(sc, eqx.is_inexact_array)
    forward = jax.jit(lambda p: functional(fj.simulate(eqx.combine(p, static), dt0=dt0)))
    grad = None
    if spec is not None:
        adjoint = make_adjoint(spec)
        grad = jax.jit(jax.grad(lambda p: functional(fj.simulate(eqx.combine(p, static), adjoint=adjoint,
                                                                  dt0=dt0))))
    return params, forward, grad


def timed_min(f, x, n: int) -> float:
    best = math.inf
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(x))
        best = min(best, time.perf_counter() - t0)
    return best


def rel_diffs(ref, got) -> dict[str, float]:
    """Per leaf, the largest |got - ref| over that leaf's largest |ref|, floored at 1e-6 of the largest of all
    leaves (a gradient below that is compared with the floor, as ``tests/test_adjoint.py`` does)."""
    scale = max(float(np.max(np.abs(np.asarray(x)))) for x in jax.tree.leaves(ref))
    out = {}
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(ref)[0], jax.tree.leaves(got), strict=True):
        a, b = np.asarray(a), np.asarray(b)
        if a.size:
            out[jax.tree_util.keystr(path)] = (float(np.max(np.abs(a - b)))
                                               / max(float(np.max(np.abs(a))), 1e-6 * scale))
    return out


def max_rel_diff(ref, got) -> tuple[float, str]:
    """The largest of :func:`rel_diffs` and the leaf where it is."""
    where, worst = max(rel_diffs(ref, got).items(), key=lambda kv: kv[1])
    return worst, (where if worst > 0 else "")


# ----------------------------------------------------------------------------------------------------------------
# the peak RSS of one case, in a fresh process


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _rss_mib() -> float:
    """The current resident set (VmRSS), MiB."""
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmRSS:")) / 1024.0


def _reset_peak() -> bool:
    """Reset the peak RSS to the current RSS (Linux >= 4.0: ``/proc/self/clear_refs``), so that the next
    ``ru_maxrss`` is the peak of what runs after it; False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def rss_child(case: dict) -> dict:
    """Run in the subprocess: import (done), the forward J compiled and run once, then the gradient compiled and
    run twice. ``rss_delta``: the peak after the first gradient minus the RSS after the forward run (compilation
    and the first run's set-up included); ``run_delta``: the peak of the second run alone (the peak reset before
    it) minus the RSS before it, the memory a gradient itself takes."""
    sc = build_scenario(case["scenario"], case["horizon"])
    params, forward, grad = programs(sc, case["adjoint"], case.get("dt0"))
    jax.block_until_ready(forward(params))
    base, base_peak = _rss_mib(), _maxrss_mib()
    compiled = grad.lower(params).compile()
    after_compile = _maxrss_mib()
    jax.block_until_ready(compiled(params))
    peak = _maxrss_mib()
    before_run = _rss_mib()
    reset = _reset_peak()
    jax.block_until_ready(compiled(params))
    run_peak = _maxrss_mib()
    return {"rss_forward_mib": base, "rss_forward_peak_mib": base_peak, "rss_after_compile_peak_mib": after_compile,
            "rss_peak_mib": peak, "rss_delta_mib": peak - base, "rss_before_second_run_mib": before_run,
            "run_delta_mib": (run_peak - before_run) if reset else None}


def rss_of(case: dict) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--rss-child", json.dumps(case)], capture_output=True,
                          text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        print(proc.stderr[-2000:], file=sys.stderr)
        return {"rss_error": f"subprocess exited {proc.returncode}"}
    return json.loads(lines[-1])


# ----------------------------------------------------------------------------------------------------------------


_COMPILED: dict = {}  # (scenario, adjoint, dt0) -> (compiled gradient, compile s): one program serves every horizon


def measure(name: str, horizon: float, segment_steps: list[int], repeats: int, blocks: int, rss: str,
            dt0: float | None, forward_mode: bool = False) -> list[dict]:
    sc = build_scenario(name, horizon)
    duration = float(sc.simulation.duration_s)
    params, forward, _ = programs(sc, None, dt0)
    tr = fj.simulate(sc, dt0=dt0)
    steps = int(tr.stats["num_steps"])
    accepted = int(tr.stats["num_accepted_steps"])
    jax.block_until_ready(forward(params))
    cap = 1 << steps.bit_length()  # the smallest power of two above the step count
    main = [{"kind": "recursive"}, {"kind": "segmented", "segment_steps": 512}]
    extra = [{"kind": "segmented", "segment_steps": s} for s in segment_steps if s != 512]
    specs = main + extra + [{"kind": "fixed", "max_steps": cap}]
    label = (f"seed, {horizon:g} orbit{'s' if horizon != 1 else ''}" if name == "seed"
             else f"tumbling, {horizon:g} s")
    print(f"\n{label}: {duration:.0f} s, {steps} steps ({accepted} accepted), "
          f"{sc.simulation.num_outputs} outputs", flush=True)
    rows, ref, fm = [], None, None
    if forward_mode:  # the reference of tests/test_adjoint.py: the same solve differentiated in forward mode
        key = (name, "forward-mode", dt0)
        if key not in _COMPILED:
            static = eqx.partition(sc, eqx.is_inexact_array)[1]
            jac = jax.jit(jax.jacfwd(lambda p: functional(fj.simulate(
                eqx.combine(p, static), adjoint=diffrax.ForwardMode(), dt0=dt0))))
            t0 = time.perf_counter()
            _COMPILED[key] = (jac.lower(params).compile(), time.perf_counter() - t0)
        t0 = time.perf_counter()
        fm = jax.block_until_ready(_COMPILED[key][0](params))
        print(f"  forward-mode reference (jax.jacfwd, diffrax.ForwardMode()): compile {_COMPILED[key][1]:.1f} s, "
              f"one call {time.perf_counter() - t0:.2f} s", flush=True)
    for spec in specs:
        key = (name, json.dumps(spec, sort_keys=True), dt0)
        reused = key in _COMPILED
        if not reused:
            _, _, grad = programs(sc, spec, dt0)
            t0 = time.perf_counter()
            compiled = grad.lower(params).compile()
            _COMPILED[key] = (compiled, time.perf_counter() - t0)
        compiled, compile_s = _COMPILED[key]
        g = jax.block_until_ready(compiled(params))
        ma = compiled.memory_analysis()
        t_grad, t_fwd = math.inf, math.inf
        for _ in range(blocks):  # alternating blocks: the machine may be shared
            t_grad = min(t_grad, timed_min(compiled, params, repeats))
            t_fwd = min(t_fwd, timed_min(forward, params, repeats))
        if spec["kind"] == "recursive":
            ref = g
        row = {"scenario": name, "case": label, "horizon": horizon, "duration_s": duration, "dt0": dt0,
               "num_outputs": sc.simulation.num_outputs, "steps": steps, "accepted_steps": accepted,
               "adjoint": adjoint_label(spec), "adjoint_spec": spec, "compile_s": compile_s,
               "compiled_here": not reused, "forward_ms": 1e3 * t_fwd, "gradient_ms": 1e3 * t_grad,
               "forward_simulations": t_grad / t_fwd}
        row["max_rel_diff_vs_recursive"], row["worst_leaf_vs_recursive"] = max_rel_diff(ref, g)
        row["rel_diff_per_leaf_vs_recursive"] = rel_diffs(ref, g)
        if fm is not None:
            row["max_rel_diff_vs_forward_mode"], row["worst_leaf_vs_forward_mode"] = max_rel_diff(fm, g)
            row["rel_diff_per_leaf_vs_forward_mode"] = rel_diffs(fm, g)
        if ma is not None:
            row.update(temp_bytes=ma.temp_size_in_bytes, argument_bytes=ma.argument_size_in_bytes,
                       output_bytes=ma.output_size_in_bytes, alias_bytes=ma.alias_size_in_bytes,
                       xla_peak_mib=(ma.temp_size_in_bytes + ma.argument_size_in_bytes
                                     + ma.output_size_in_bytes) / 2**20)
        if rss == "all" or (rss == "main" and spec not in extra):
            row.update(rss_of({"scenario": name, "horizon": horizon, "adjoint": spec, "dt0": dt0}))
        rows.append(row)
        print_row(row, flush=True)
    return rows


HEAD = (f"{'case':<19} {'adjoint':<35} {'steps':>6} {'fwd ms':>8} {'grad ms':>9} {'x fwd':>6} {'compile s':>10} "
        f"{'XLA MiB':>9} {'RSS +MiB':>9} {'run +MiB':>9} {'peak RSS':>9} {'vs recursive':>12} {'vs fwd-mode':>11}")


def print_row(r: dict, flush=False) -> None:
    def num(key, fmt):
        v = r.get(key)
        return format(v, fmt) if isinstance(v, (int, float)) else "-"

    print(f"{r['case']:<19} {r['adjoint']:<35} {r['steps']:>6} {r['forward_ms']:>8.2f} {r['gradient_ms']:>9.2f} "
          f"{r['forward_simulations']:>6.2f} {r['compile_s']:>9.1f}{' ' if r['compiled_here'] else '*'} "
          f"{num('xla_peak_mib', '9.2f'):>9} {num('rss_delta_mib', '9.0f'):>9} {num('run_delta_mib', '9.1f'):>9} "
          f"{num('rss_peak_mib', '9.0f'):>9} "
          f"{r['max_rel_diff_vs_recursive']:>12.1e} {num('max_rel_diff_vs_forward_mode', '11.1e'):>11}", flush=flush)


def write(args, load_start, repeats, blocks, rows) -> None:
    machine = {"cpu": platform.processor() or platform.machine(), "usable_cpus": usable_cpu_count(),
               "load_average_start": load_start, "python": platform.python_version(), "jax": package_version("jax"),
               "jaxlib": package_version("jaxlib"), "diffrax": package_version("diffrax"),
               "equinox": package_version("equinox"), "commit": git_commit()}
    try:
        machine["cpu_model"] = next(ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text()
                                    .splitlines() if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    machine["load_average_end"] = os.getloadavg()
    write_results(args.out, {"machine": machine, "functional": "sum |p|^2 + (1000 s)^2 |v|^2 over all outputs",
                             "repeats": repeats, "blocks": blocks, "dt0": args.dt0, "rows": rows})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--orbits", type=float, nargs="*", default=None,
                    help="seed scenario horizons in orbits (default 1 10 40)")
    ap.add_argument("--tumbling", type=float, default=None,
                    help="tumbling pair horizon in s (default 3000; 0: skip)")
    ap.add_argument("--segment-steps", type=int, nargs="*", default=None,
                    help="extra DiscreteAdjoint(segment_steps=...) cases (default 128 2048)")
    ap.add_argument("--repeats", type=int, default=5, help="calls per timing block (default 5)")
    ap.add_argument("--blocks", type=int, default=3, help="alternating gradient/forward blocks (default 3)")
    ap.add_argument("--rss", choices=("main", "all", "none"), default="main",
                    help="peak-RSS subprocesses: for the three main adjoints (default), every case, or none")
    ap.add_argument("--forward-mode", action="store_true",
                    help="also compare every gradient with jax.jacfwd through diffrax.ForwardMode()")
    ap.add_argument("--dt0", type=float, default=None,
                    help="initial step passed to every simulate (default None: each solve's own choice)")
    ap.add_argument("--json", "--out", dest="out", type=Path, default=DEFAULT_OUT,
                    help=f"JSON results (default {DEFAULT_OUT})")
    ap.add_argument("--quick", action="store_true",
                    help="seed scenario, 1 orbit, no extra segment sizes, no tumbling pair, 2 repeats")
    ap.add_argument("--rss-child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.rss_child is not None:
        print(json.dumps(rss_child(json.loads(args.rss_child))))
        return 0
    if args.quick:
        orbits = args.orbits or [1.0]
        tumbling = args.tumbling or 0.0
        segment_steps = args.segment_steps or []
        repeats, blocks = min(args.repeats, 2), min(args.blocks, 2)
    else:
        orbits = args.orbits if args.orbits is not None else [1.0, 10.0, 40.0]
        tumbling = 3000.0 if args.tumbling is None else args.tumbling
        segment_steps = [128, 2048] if args.segment_steps is None else args.segment_steps
        repeats, blocks = args.repeats, args.blocks
    load_start = os.getloadavg()
    print(f"load average at start: {load_start}")
    cases = [("seed", k) for k in orbits] + ([("tumbling", tumbling)] if tumbling > 0 else [])
    rows = []
    for name, horizon in cases:
        rows += measure(name, horizon, segment_steps, repeats, blocks, args.rss, args.dt0, args.forward_mode)
        write(args, load_start, repeats, blocks, rows)  # after every case: a long run keeps what it measured
    print()
    print(HEAD)
    print("-" * len(HEAD))
    for r in rows:
        print_row(r)
    print("compile s: lower + compile of the gradient (*: the same program as above, compiled once for every "
          "horizon); XLA MiB: temp + argument + output of the compiled gradient; in a fresh process per case: "
          "RSS +MiB: peak RSS after compiling and running the gradient once minus the RSS after the forward run; "
          "run +MiB: the peak of a second run alone minus the RSS before it; peak RSS: the process's peak, MiB; "
          "vs recursive / vs fwd-mode: max relative difference of the gradient per leaf")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
