"""Cost of a gradient of the tracking cost J: time, memory and compile time for several diffrax adjoints.

The seed tuning scenario (``examples/seed_tuning.toml``: PD control with smooth actuator limits, J2 and drag
on, rtol = atol = 1e-8, Tsit5). For each adjoint it measures, on one jit-compiled program per adjoint:

- *forward*: one evaluation of J, ``jax.jit(fj.tracking_cost)`` (the adjoint plays no part in it);
- *gradient*: ``jax.jit(jax.grad(J))`` with respect to the whole scenario (every floating-point leaf) for the
  reverse-mode adjoints: ``tracking_cost``'s default, ``fj.DiscreteAdjoint(max_steps=1024)`` (``default``; also
  with respect to the 12 gains only, ``gains``, what ``fj.tune`` differentiates), the same storing the class's
  default of 4096 steps (``stored4096``, 12 gains), ``diffrax.RecursiveCheckpointAdjoint()`` (diffrax's default,
  ``recursive``: whole scenario and gains only), the same with ``checkpoints=k``, and
  ``diffrax.BacksolveAdjoint()``; for forward mode, ``jax.jit(jax.jacfwd(J))`` over the
  12 gains only, with ``diffrax.ForwardMode()``;
  ``BacksolveAdjoint`` cannot differentiate with respect to the horizon (it is diffeqsolve's ``t1``), so
  there the horizon is held fixed (``lax.stop_gradient``); its backward solve reconstructs the state by
  integrating the closed loop backwards in time, where the damping of the attitude loop becomes growth,
  so it is run only at the short ``--backsolve-horizons`` (one timed call);
- the *gradient cost in forward simulations*, t_grad / t_forward, both steady-state medians measured
  in alternating blocks at the same horizon (the machine may be shared), through jit's dispatch;
- memory: XLA's ``memory_analysis()`` of each compiled program (temporary buffers, arguments, outputs), and
  the process's peak RSS after each configuration (monotonic: it only shows growth);
- compile time: tracing + lowering, and XLA compilation, each separately.

The horizon ``[tuning] horizon_s`` is an array leaf of the scenario, so one compiled program serves every
horizon: the memory a program allocates is fixed when it is compiled (by ``max_steps`` and the number of
checkpoints), and a longer horizon is paid for in time (more steps, and recomputation once the steps
outnumber the checkpoints). Each gradient is also compared with the default adjoint's at the same horizon
(max relative difference over the gains J is sensitive to, see :func:`gain_rel_diff`).

Usage (from the repository root)::

    python benchmarks/gradients.py --quick                       # smoke run: horizons 100, 200 s
    python benchmarks/gradients.py                               # horizons 750, 1500, 3000, 6000 s
    python benchmarks/gradients.py --horizons 3000 --checkpoints 16,64 --adjoints default,checkpoints,forward

Results go to ``benchmarks/results/gradients.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import resource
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
from formation_jax._campaigns.tuning import with_gains  # noqa: E402
from formation_jax._models.params import model_params  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import git_commit, package_version, usable_cpu_count  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "examples" / "seed_tuning.toml"
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "gradients.json"
ADJOINT_KINDS = ("default", "gains", "stored4096", "recursive", "checkpoints", "backsolve", "forward")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=SCENARIO, help=f"tuning scenario (default {SCENARIO.name})")
    ap.add_argument("--horizons", default=None,
                    help='horizons [s], comma-separated (default "750,1500,3000,6000"; --quick: "100,200")')
    ap.add_argument("--checkpoints", default="16,64,256",
                    help='checkpoint counts k of RecursiveCheckpointAdjoint(checkpoints=k) (default "16,64,256")')
    ap.add_argument("--adjoints", default=",".join(ADJOINT_KINDS),
                    help=f"adjoints to run, comma-separated, from {', '.join(ADJOINT_KINDS)} (default all)")
    ap.add_argument("--backsolve-horizons", default=None,
                    help='horizons [s] for BacksolveAdjoint (default "50,100"; --quick: "50")')
    ap.add_argument("--repeats", type=int, default=None,
                    help="rounds of 3 forward and 3 gradient calls per measurement (default 40)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON results (default {DEFAULT_OUT})")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: horizons 100, 200 s, 2 repeats (explicit flags still win)")
    args = ap.parse_args(argv)
    if args.horizons is None:
        args.horizons = "100,200" if args.quick else "750,1500,3000,6000"
    if args.backsolve_horizons is None:
        args.backsolve_horizons = "50" if args.quick else "50,100"
    if args.repeats is None:
        args.repeats = 2 if args.quick else 40
    try:
        args.horizon_list = [float(h) for h in args.horizons.split(",") if h.strip()]
        args.backsolve_list = [float(h) for h in args.backsolve_horizons.split(",") if h.strip()]
        args.checkpoint_list = [int(k) for k in args.checkpoints.split(",") if k.strip()]
    except ValueError:
        ap.error("--horizons and --checkpoints take comma-separated numbers")
    if not args.horizon_list or min(args.horizon_list) <= 0 or min(args.backsolve_list, default=1.0) <= 0:
        ap.error("--horizons, --backsolve-horizons: at least one horizon, all > 0")
    if args.checkpoint_list and min(args.checkpoint_list) < 1:
        ap.error("--checkpoints: counts must be >= 1")
    args.adjoint_kinds = [a.strip().lower() for a in args.adjoints.split(",") if a.strip()]
    unknown = [a for a in args.adjoint_kinds if a not in ADJOINT_KINDS]
    if unknown or not args.adjoint_kinds:
        ap.error(f"--adjoints: unknown {unknown} (known: {', '.join(ADJOINT_KINDS)})")
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    return args


# ----------------------------------------------------------------------------------------------
# What is measured


def at_horizon(sc: fj.Scenario, horizon_s: float) -> fj.Scenario:
    """The scenario with ``[tuning] horizon_s`` replaced (an array leaf: no recompilation)."""
    return eqx.tree_at(lambda s: s.tuning.horizon_s, sc, jnp.asarray(horizon_s, dtype=jnp.float64))


def adjoint_configs(args) -> list[dict]:
    """``name``, ``mode`` ("reverse" | "reverse-gains" | "forward") and the diffrax adjoint of each configuration."""
    out = []
    # adjoint None: tracking_cost's default, fj.DiscreteAdjoint(max_steps=1024) (what tune uses)
    if "default" in args.adjoint_kinds:
        out.append({"name": "default: DiscreteAdjoint(max_steps=1024)", "mode": "reverse", "reference": True,
                    "adjoint": None, "horizons": args.horizon_list})
    if "gains" in args.adjoint_kinds:
        out.append({"name": "default, w.r.t. the 12 gains (what tune does)",
                    "mode": "reverse-gains", "adjoint": None, "horizons": args.horizon_list})
    if "stored4096" in args.adjoint_kinds:
        out.append({"name": "fj.DiscreteAdjoint() (4096 steps stored), 12 gains",
                    "mode": "reverse-gains", "adjoint": fj.DiscreteAdjoint(), "horizons": args.horizon_list})
    if "recursive" in args.adjoint_kinds:
        out.append({"name": "RecursiveCheckpointAdjoint() (diffrax's default)", "mode": "reverse",
                    "adjoint": diffrax.RecursiveCheckpointAdjoint(), "horizons": args.horizon_list})
        out.append({"name": "RecursiveCheckpointAdjoint(), w.r.t. the 12 gains",
                    "mode": "reverse-gains", "adjoint": diffrax.RecursiveCheckpointAdjoint(),
                    "horizons": args.horizon_list})
    if "checkpoints" in args.adjoint_kinds:
        for k in args.checkpoint_list:
            out.append({"name": f"RecursiveCheckpointAdjoint(checkpoints={k})", "mode": "reverse",
                        "adjoint": diffrax.RecursiveCheckpointAdjoint(checkpoints=k), "horizons": args.horizon_list})
    if "backsolve" in args.adjoint_kinds:
        # the backward (adjoint) solve uses the forward solve's Tsit5 and PID controller at the scenario's
        # rtol/atol unless told otherwise
        out.append({"name": "BacksolveAdjoint() (horizon fixed)", "mode": "reverse", "fixed_horizon": True,
                    "adjoint": diffrax.BacksolveAdjoint(), "horizons": args.backsolve_list, "repeats": 1})
    if "forward" in args.adjoint_kinds:
        out.append({"name": "ForwardMode() + jacfwd (12 gains)", "mode": "forward",
                    "adjoint": diffrax.ForwardMode(), "horizons": args.horizon_list})
    return out


def gradient_function(cfg: dict):
    """``sc -> dJ/dgains`` (12 numbers: kp then kd), jit-compiled with the configuration's adjoint.

    Reverse mode differentiates with respect to the whole scenario and then picks the gains out (or, mode
    "reverse-gains", with respect to the 12 gains only, as :func:`formation_jax.tune` does); forward mode
    pushes 12 tangents (one per gain) through the solve with ``jax.jacfwd``. With ``fixed_horizon`` the
    horizon gets no gradient (``BacksolveAdjoint`` rejects a tangent on ``t1``)."""
    adjoint = cfg["adjoint"]
    if cfg["mode"] == "reverse":
        def J(s):
            if cfg.get("fixed_horizon"):
                s = eqx.tree_at(lambda x: x.tuning.horizon_s, s, jax.lax.stop_gradient(s.tuning.horizon_s))
            return fj.tracking_cost(s, adjoint=adjoint)

        def grad(sc):
            g = jax.grad(J)(sc)
            return g, jnp.concatenate([g.control.kp, g.control.kd])
    else:
        diff = jax.grad if cfg["mode"] == "reverse-gains" else jax.jacfwd

        def grad(sc):
            def J(gains):
                return fj.tracking_cost(with_gains(sc, gains[:6], gains[6:]), adjoint=adjoint)

            g = diff(J)(jnp.concatenate([sc.control.kp, sc.control.kd]))
            return g, g
    return jax.jit(grad)


def compile_timed(fn, *example):
    """``(compiled, trace_lower_s, compile_s)``."""
    t0 = time.perf_counter()
    lowered = fn.lower(*example)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, t1 - t0, time.perf_counter() - t1


def memory_of(compiled) -> dict | None:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # not every backend/version provides it
        return None
    if ma is None:
        return None
    keys = ("temp_size_in_bytes", "argument_size_in_bytes", "output_size_in_bytes", "alias_size_in_bytes",
            "generated_code_size_in_bytes")
    mem = {k: int(getattr(ma, k)) for k in keys if hasattr(ma, k)}
    mem["peak_estimate_bytes"] = (mem.get("temp_size_in_bytes", 0) + mem.get("argument_size_in_bytes", 0)
                                  + mem.get("output_size_in_bytes", 0) - mem.get("alias_size_in_bytes", 0))
    return mem


def gain_rel_diff(g, g_ref, gains, J) -> float:
    """max_i |g_i - g_ref_i| / |g_ref_i| over the gains J is sensitive to: |k_i g_ref_i| > 1e-9 J (the
    rotation y and z gains have derivatives at rounding level here: the half turn is about x)."""
    g, g_ref, gains = (np.asarray(x, dtype=float) for x in (g, g_ref, gains))
    keep = np.abs(gains * g_ref) > 1e-9 * abs(J)
    return float(np.max(np.abs(g - g_ref)[keep] / np.abs(g_ref[keep])))


def max_rss_mib() -> float:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024  # bytes on macOS, KiB on Linux


def time_pair(f_fwd, f_grad, sc, repeats: int, block: int = 3) -> tuple[dict, object]:
    """Steady-state wall and CPU times of the forward and gradient programs, and the last gradient.

    Both are called through ``jax.jit``'s dispatch (a ``Compiled`` object's Python call path adds a fixed
    ~0.4 ms per call here, which would flatter the ratio of sub-millisecond programs). Each of the ``repeats``
    rounds times ``block`` forward calls, then ``block`` gradient calls: blocks rather than strict alternation,
    because the first call after the other program runs slower (the CPU runtime's worker threads are still
    spinning), and rounds so that a change of machine load hits both. The times are medians over all calls; the
    gradient's cost in forward simulations is the median over the rounds of each round's ratio (its gradient
    median over its forward median), a paired measurement: on a shared machine whose speed drifts by tens of
    percent within seconds, each round's two programs run at nearly the same speed. With one repeat there is no
    warm-up call (for the slow BacksolveAdjoint) and one call each."""
    jax.block_until_ready(f_fwd(sc))
    if repeats > 1:
        jax.block_until_ready(f_grad(sc))
    else:
        block = 1
    fw, fc, gw, gc, ratios, ratios_cpu = [], [], [], [], [], []
    g = None
    med = statistics.median
    for _ in range(repeats):
        n = len(fw)
        for f, wall, cpu in ((f_fwd, fw, fc), (f_grad, gw, gc)):
            for _ in range(block):
                c0, t0 = time.process_time(), time.perf_counter()
                out = jax.block_until_ready(f(sc))
                wall.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                if f is f_grad:
                    g = out
        ratios.append(med(gw[n:]) / med(fw[n:]))
        ratios_cpu.append(med(gc[n:]) / max(med(fc[n:]), 1e-12))
    return {"forward_wall_s": med(fw), "forward_cpu_s": med(fc), "grad_wall_s": med(gw), "grad_cpu_s": med(gc),
            "forward_wall_all_s": fw, "grad_wall_all_s": gw, "round_ratios": ratios,
            "grad_cost_in_forwards": med(ratios), "grad_cost_in_forwards_cpu": med(ratios_cpu),
            "ratio_of_medians": med(gw) / med(fw)}, g


def solver_steps(sc: fj.Scenario) -> dict:
    """Steps of the solve that J integrates (the formation state plus the running cost)."""
    from formation_jax._campaigns.cost import cost_vector_field, cost_weights
    from formation_jax._models.relative.dynamics import initial_state
    from formation_jax._solve.integrate import integrate

    @jax.jit
    def steps(s):
        w = cost_weights(s)
        sol = integrate(s, cost_vector_field, (initial_state(s, model_params(s)), jnp.zeros_like(w.horizon_s)),
                        (model_params(s), s.control, w), t1=w.horizon_s, ts=None)
        return sol.stats["num_accepted_steps"], sol.stats["num_rejected_steps"]

    acc, rej = steps(sc)
    return {"accepted": int(acc), "rejected": int(rej)}


def vector_field_costs(sc: fj.Scenario, n: int = 20000) -> dict:
    """Wall time [us] of one evaluation of J's vector field, and of one evaluation plus its VJP with respect
    to the state and every argument (what the backward pass runs at each stage of each step), each inside a
    ``lax.fori_loop`` of ``n`` evaluations whose state changes from one to the next (no dispatch overhead,
    nothing hoisted)."""
    from formation_jax._campaigns.cost import cost_vector_field, cost_weights
    from formation_jax._models.relative.dynamics import initial_state

    w = cost_weights(sc)
    prm = model_params(sc)
    y0 = (initial_state(sc, prm), jnp.zeros_like(w.horizon_s))
    fargs = (prm, sc.control, w)

    def evals(y, a):
        def body(i, y):
            dy = cost_vector_field(0.1 * i, y, a)
            return jax.tree.map(lambda u, v: u + 1e-3 * v, y, dy)
        return jax.lax.fori_loop(0, n, body, y)

    def vjps(y, a):
        def body(i, carry):
            y, acc = carry
            dy, pull = jax.vjp(lambda y, a: cost_vector_field(0.1 * i, y, a), y, a)
            _, ct_a = pull(dy)
            return jax.tree.map(lambda u, v: u + 1e-3 * v, y, dy), jax.tree.map(jnp.add, acc, ct_a)
        return jax.lax.fori_loop(0, n, body, (y, jax.tree.map(jnp.zeros_like, a)))

    out = {}
    for name, fn in (("eval_us", evals), ("eval_and_vjp_us", vjps)):
        f = jax.jit(fn)
        jax.block_until_ready(f(y0, fargs))
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(y0, fargs))
            best = min(best, time.perf_counter() - t0)
        out[name] = best / n * 1e6
    out["ratio"] = out["eval_and_vjp_us"] / out["eval_us"]
    return out


def machine_info() -> dict:
    return {
        "jax_backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "cpu_count": os.cpu_count(),
        "usable_cpu_count": usable_cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "versions": {p: package_version(p)
                     for p in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "formation-jax")},
        "load_average_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "git_commit": git_commit(),
    }


# ----------------------------------------------------------------------------------------------
# Report


def _kib(b) -> str:
    return "-" if b is None else f"{b / 1024:,.0f}"


def print_tables(res: dict) -> None:
    info, settings = res["machine"], res["settings"]
    load = info["load_average_1_5_15"]
    print()
    print(f"gradient of J: {settings['scenario']}, Tsit5, rtol = {settings['rtol']:g}, atol = {settings['atol']:g}, "
          f"max_steps = {settings['max_steps']}")
    print(f"machine: {info['jax_backend']} ({info['device_kind']}), {info['usable_cpu_count']} usable CPUs"
          + (f", load average {load[0]:.2f} at start" if load else "")
          + f"; jax {info['versions']['jax']}, diffrax {info['versions']['diffrax']}")
    print("solver steps of J's solve (accepted + rejected): "
          + ", ".join(f"{h} s: {s['accepted']}+{s['rejected']}" for h, s in res["steps"].items()))
    vf = res["vector_field"]
    print(f"vector field of J (in a fori_loop): {vf['eval_us']:.2f} us per evaluation, {vf['eval_and_vjp_us']:.2f} us "
          f"evaluation + VJP ({vf['ratio']:.1f}x)")
    print()
    print("time: forward J [ms] / gradient [ms] = the gradient's cost in forward simulations (wall; CPU in brackets)")
    hs = sorted({m["horizon_s"] for r in res["adjoints"] for m in r.get("by_horizon", [])})
    head = f"{'adjoint':<42}" + "".join(f"{f'{h:g} s':>31}" for h in hs)
    print(head)
    print("-" * len(head))
    for r in res["adjoints"]:
        if r.get("error"):
            print(f"{r['name']:<42} failed: {r['error']}")
            continue
        by = {m["horizon_s"]: m for m in r["by_horizon"]}
        cells = []
        for h in hs:
            m = by.get(h)
            cells.append("-" if m is None else
                         f"{m['forward_wall_s'] * 1e3:.1f} / {m['grad_wall_s'] * 1e3:.1f} = "
                         f"{m['grad_cost_in_forwards']:.1f}x ({m['grad_cost_in_forwards_cpu']:.1f}x)")
        print(f"{r['name']:<42}" + "".join(f"{c:>31}" for c in cells))
    print()
    print("memory of the compiled program (XLA memory_analysis, KiB; one program serves every horizon), compile times,")
    print("and the gradient's agreement with the default adjoint's")
    head = (f"{'adjoint':<42} {'temp':>7} {'args':>5} {'out':>5} {'peak est':>9} {'RSS MiB':>8} "
            f"{'trace s':>8} {'compile s':>10} {'rel diff vs default':>20}")
    print(head)
    print("-" * len(head))
    for r in [{"name": "forward J (no gradient)", **res["forward"]}, *res["adjoints"]]:
        if r.get("error"):
            continue
        mem = r["memory"] or {}
        diff = r.get("max_rel_diff_vs_default")
        print(f"{r['name']:<42} {_kib(mem.get('temp_size_in_bytes')):>7} {_kib(mem.get('argument_size_in_bytes')):>5} "
              f"{_kib(mem.get('output_size_in_bytes')):>5} {_kib(mem.get('peak_estimate_bytes')):>9} "
              f"{r['max_rss_mib_after']:>8.0f} {r['trace_lower_s']:>8.1f} {r['compile_s']:>10.1f} "
              f"{'-' if diff is None else f'{diff:.1e}':>20}")
    print()
    print("forward / gradient: steady-state medians of calls in alternating blocks; Nx: the median over the rounds of "
          "each round's t_grad / t_forward (paired), at the same horizon.")
    print("RSS MiB: the process's peak resident set after that configuration (cumulative: it only shows growth).")
    print("rel diff: max over the gains J is sensitive to of |g_i - g_default_i| / |g_default_i|, every horizon run.")
    print()


def main(argv=None) -> int:
    args = parse_args(argv)
    info = machine_info()
    sc0 = fj.load_scenario(args.scenario)
    if sc0.control is None:
        print(f"{args.scenario}: the scenario has no [control] section", file=sys.stderr)
        return 2
    settings = {
        "scenario": str(args.scenario.relative_to(ROOT) if args.scenario.is_relative_to(ROOT) else args.scenario),
        "controller": type(sc0.control).__name__,
        "j2": bool(sc0.perturbations.j2), "drag": bool(sc0.perturbations.drag),
        "rtol": float(sc0.simulation.rtol), "atol": float(sc0.simulation.atol),
        "max_steps": int(sc0.simulation.max_steps), "solver": "Tsit5",
        "horizons_s": args.horizon_list, "backsolve_horizons_s": args.backsolve_list,
        "repeats": args.repeats, "quick": args.quick,
        "gradient": "reverse: jax.grad w.r.t. the whole scenario; forward: jax.jacfwd over the 12 gains",
    }
    print(f"{info['jax_backend']} / {info['device_kind']}, {info['usable_cpu_count']} usable CPUs; "
          f"horizons {args.horizon_list} s", flush=True)
    gains = np.concatenate([np.asarray(sc0.control.kp), np.asarray(sc0.control.kd)])
    configs = adjoint_configs(args)
    all_h = sorted({h for cfg in configs for h in cfg["horizons"]} | set(args.horizon_list))
    scs = {h: at_horizon(sc0, h) for h in all_h}

    f_fwd = jax.jit(lambda s: fj.tracking_cost(s))
    fwd, tl, tc = compile_timed(f_fwd, scs[all_h[0]])
    forward = {"trace_lower_s": tl, "compile_s": tc, "memory": memory_of(fwd),
               "J": {str(h): float(fwd(s)) for h, s in scs.items()}, "max_rss_mib_after": max_rss_mib()}
    print(f"forward J: compiled in {tl:.1f} + {tc:.1f} s; J = {forward['J']}", flush=True)
    steps = {f"{h:g}": solver_steps(s) for h, s in scs.items()}
    vf = vector_field_costs(sc0)
    print(f"vector field of J: {vf['eval_us']:.2f} us per evaluation, {vf['eval_and_vjp_us']:.2f} us with its VJP "
          f"({vf['ratio']:.1f}x)", flush=True)

    rows, ref_grad, ref_cache = [], None, {}

    def reference(h):  # the default adjoint's gains gradient at horizon h
        if h not in ref_cache:
            ref_cache[h] = np.asarray(ref_grad(scs[h])[1])
        return ref_cache[h]

    for cfg in configs:
        row = {"name": cfg["name"], "mode": cfg["mode"], "adjoint": repr(cfg["adjoint"])}
        print(f"{cfg['name']}: compiling ...", flush=True)
        try:
            grad_jit = gradient_function(cfg)
            grad, tl, tc = compile_timed(grad_jit, scs[cfg["horizons"][0]])
            row.update(trace_lower_s=tl, compile_s=tc, memory=memory_of(grad), by_horizon=[])
            if cfg.get("reference"):
                ref_grad = grad
            diffs = []
            for h in cfg["horizons"]:
                s = scs[h]
                repeats = cfg.get("repeats", args.repeats)
                m, g = time_pair(f_fwd, grad_jit if repeats > 1 else grad, s, repeats)
                g = np.asarray(g[1])
                if not np.all(np.isfinite(g)):
                    raise FloatingPointError(f"non-finite gradient at {h:g} s: {g}")
                m.update(horizon_s=h, max_rss_mib_after=max_rss_mib(), grad_gains=g.tolist())
                if ref_grad is not None:
                    m["rel_diff_vs_default"] = gain_rel_diff(g, reference(h), gains, forward["J"][str(h)])
                    diffs.append(m["rel_diff_vs_default"])
                row["by_horizon"].append(m)
                print(f"   {h:g} s: forward {m['forward_wall_s'] * 1e3:.2f} ms, gradient "
                      f"{m['grad_wall_s'] * 1e3:.2f} ms, {m['grad_cost_in_forwards']:.1f} forward simulations"
                      + (f", rel diff vs default {diffs[-1]:.1e}" if diffs else ""), flush=True)
            if diffs:
                row["max_rel_diff_vs_default"] = max(diffs)
        except Exception as err:  # report a failing adjoint and go on with the others
            text = str(err).strip()
            row["error"] = f"{type(err).__name__}: {text.splitlines()[0] if text else ''}"[:300]
            print(f"   failed: {row['error']}", flush=True)
        row["max_rss_mib_after"] = max_rss_mib()
        rows.append(row)

    res = {
        "benchmark": "gradient of the tracking cost J (benchmarks/gradients.py)",
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "command": " ".join(["python", "benchmarks/gradients.py", *(sys.argv[1:] if argv is None else argv)]),
        "machine": info, "settings": settings, "steps": steps, "vector_field": vf, "forward": forward,
        "adjoints": rows,
    }
    print_tables(res)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 1 if any(r.get("error") for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
