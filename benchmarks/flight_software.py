"""Flight software's cost: a 1 Hz sampled loop with thrusters and wheels against the continuous loop, one run and in
Monte Carlo, with scipy's ``solve_ivp`` of the continuous loop as the naive alternative, all in the same run.

The scenario is ``examples/seed_tuning.toml`` as ``notebooks/07_flight_software.ipynb`` flies it: a 20 kg follower
(drag area 0.2 m^2) driven by the example's PD gains from 10 m behind the leader to [100, 70, 50] m and half a turn
about x, on the seed orbit (e = 0.2, 250 km perigee). Here J2 and drag are off and the leader is Keplerian, so that
the plain-numpy model of ``benchmarks/_scipy_model.py`` is the same plant. One orbit (7500 s; the period is 7505 s),
rtol = atol = 1e-8, outputs every 60 s.

- **1 Hz loop**: ``[control] period_s = 1`` (7500 ticks), six 50 mN thrusters on the faces of a 0.5 m cube (Basilisk's
  Schmitt trigger, minimum on-time 20 ms), three reaction wheels, 0.5 kg of propellant. The solve stops at every
  tick and at every pulse edge.
- **continuous**: the same scenario without ``period_s`` and without the hardware: the PD law applied at every
  instant through its smooth 5 N / 0.01 N m limits, as in notebook 03.
- **scipy RK45**: the continuous loop, the same PD law with the same smooth limits, written in numpy on top of
  ``_scipy_model.NumpyFormation``'s vector field, one ``solve_ivp`` call; its final position is compared with
  formation_jax's continuous run.

What is timed:

1. one ``fj.simulate`` of each loop: the first call (tracing and compiling) and the median of ``--repeats`` warm
   calls (with ``jax.block_until_ready``); the solver steps;
2. ``fj.monte_carlo`` of each loop over the same drawn samples (the dispersions of ``benchmarks/montecarlo.py``
   without the drag coefficient: position 1 m, velocity 1 mm/s, attitude 0.01 rad, rate 1e-4 rad/s per axis, mass
   and inertia 1 %), ``--chunk`` samples per compiled batch on one CPU device: a first call of one chunk compiles,
   the timed call runs all ``--samples``. The 1 Hz loop uses independent stepping (shared stepping refuses thrusters
   and wheels); the continuous loop both independent and shared (its default, with a Keplerian leader);
3. the whole command a user runs, ``python -m formation_jax montecarlo FILE.toml --out F.npz --samples N --chunk C
   --no-plots --no-progress`` (otherwise its defaults: one CPU device per usable core, the default stepping), as
   fresh processes: cold (an empty compilation cache) and warm (the same command again). ``--chunk`` (per device)
   is the in-process chunk shared over the devices; it is passed because the command's default, 2048 samples per
   device, is solved whole even for a few samples: thousands of 1 Hz flights.

Usage (from the repository root)::

    python benchmarks/flight_software.py --quick      # 8 samples, ~5 min on 2 cores
    python benchmarks/flight_software.py              # 64 samples, ~9 min on 2 cores
    python benchmarks/flight_software.py --basilisk /tmp/bskvenv/bin/python   # and a comparable Basilisk run

With ``--basilisk PYTHON`` (an interpreter that has the ``bsk`` package) a comparable Basilisk run is timed as well:
one spacecraft with point-mass gravity, six 50 mN thrusters on a 1 Hz FSW task (``forceTorqueThrForceMapping``,
``thrFiringSchmitt``), fixed-step RK4 at ``--basilisk-steps`` (0.1 and 0.01 s), for the same duration. It is not
the same problem (no leader, no relative model, a constant force request instead of the PD law): it says what a
spacecraft, thrusters and a fixed-rate task cost there per orbit, beside formation_jax's 1 Hz loop.

Results: ``benchmarks/results/flight_software.json`` (``--out``).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
DEFAULT_OUT = HERE / "results" / "flight_software.json"
DISPERSION = {
    "position_m": [1.0, 1.0, 1.0],
    "velocity_m_s": [1e-3, 1e-3, 1e-3],
    "attitude_rad": 0.01,
    "angular_velocity_rad_s": 1e-4,
    "mass_fraction": 0.01,
    "inertia_fraction": 0.01,
}
AXES = [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]


def scenario_dicts(duration_s: float, rtol: float, output_step_s: float, samples: int) -> dict[str, dict]:
    """The two scenarios as dicts (``"flight"``, ``"continuous"``), with a ``[montecarlo]`` section."""
    d = tomllib.loads((ROOT / "examples" / "seed_tuning.toml").read_text())
    d["perturbations"].update(j2=False, drag=False)
    f = d["followers"][0]
    f.update(mass_kg=20.0, drag_area_m2=0.2)
    d["simulation"].update(duration_s=duration_s, output_step_s=output_step_s, rtol=rtol, atol=rtol)
    d["montecarlo"] = {"samples": samples, "seed": 0, "dispersion": DISPERSION}
    d.pop("tuning", None)
    cont = copy.deepcopy(d)
    f["propellant_kg"] = 0.5
    f["thrusters"] = [{"position_m": [-0.25 * c for c in a], "direction": a, "max_thrust_N": 0.05, "isp_s": 70.0,
                       "min_on_time_s": 0.02} for a in AXES]
    f["wheels"] = [{"axis": a, "inertia_kg_m2": 2e-3, "max_torque_Nm": 5e-3, "max_speed_rad_s": 600.0}
                   for a in AXES[::2]]
    d["control"].update(period_s=1.0, modulator="schmitt")
    return {"flight": d, "continuous": cont}


# ----------------------------------------------------------------------------------------------
# scipy: the continuous loop in numpy


def numpy_pd_model(sc):
    """``_scipy_model.NumpyFormation`` with the PD law of ``formation_jax/_control/pd.py`` and its smooth limits:
    F = comp_t - Kp (p - p_d) - Kd (v - v_d), tau = comp_r - Kp eps_e - Kd w, with comp_t = C_t v + D_t p + n_t
    = -m (the free relative acceleration) and comp_r = C_r w + n_r = -J (the free angular acceleration), both read
    from the uncontrolled vector field (J2 and drag off: nothing else is in it)."""
    from _scipy_model import NumpyFormation

    class NumpyPD(NumpyFormation):
        def __init__(self, scenario):
            super().__init__(scenario)
            c = scenario.control
            self.kp, self.kd = np.asarray(c.kp, dtype=float), np.asarray(c.kd, dtype=float)
            self.p_d = np.asarray(c.position_m, dtype=float)
            self.v_d = np.asarray(c.velocity_m_s, dtype=float)
            self.q_d = np.asarray(c.attitude, dtype=float)
            self.F_max = None if c.max_force_N is None else float(c.max_force_N)
            self.T_max = None if c.max_torque_Nm is None else float(c.max_torque_Nm)
            if np.any(self.force) or np.any(self.torque) or self.j2 or self.drag:
                raise ValueError("the numpy PD model reads comp_t, comp_r from an unperturbed, unforced field")

        @staticmethod
        def _limit(u, u_max):
            if u_max is None:
                return u
            n = np.sqrt(u @ u)
            x = n / u_max
            return u * (1.0 - x * x / 3.0 if x < 1e-4 else np.tanh(x) / x)

        def rhs(self, t, y):
            dy = super().rhs(t, y)
            p, v, q, w = y[8:11], y[11:14], y[14:18], y[18:21]
            comp_t = -self.m_f * dy[11:14]
            comp_r = -self.J_f @ dy[18:21]
            eta_d, eps_d = self.q_d[0], -self.q_d[1:]  # conj(q_d) * q, Hamilton product, scalar first
            eps_e = eta_d * q[1:] + q[0] * eps_d + np.cross(eps_d, q[1:])
            F = comp_t - self.kp[:3] * (p - self.p_d) - self.kd[:3] * (v - self.v_d)
            tau = comp_r - self.kp[3:] * eps_e - self.kd[3:] * w
            dy[11:14] += self._limit(F, self.F_max) / self.m_f
            dy[18:21] += self.J_f_inv @ self._limit(tau, self.T_max)
            return dy

    return NumpyPD(sc)


def scipy_run(sc, rtol: float, repeats: int) -> dict:
    model = numpy_pd_model(sc)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        yT, nfev, steps = model.solve(method="RK45", rtol=rtol, atol=rtol)
        walls.append(time.perf_counter() - t0)
    return {"wall_s": statistics.median(walls), "wall_all_s": walls, "nfev": int(nfev), "accepted_steps": int(steps),
            "final_position_m": yT[8:11].tolist()}


# ----------------------------------------------------------------------------------------------
# formation_jax


def simulate_run(sc, repeats: int) -> dict:
    import jax

    import formation_jax as fj

    t0 = time.perf_counter()
    tr = jax.block_until_ready(fj.simulate(sc))
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        tr = jax.block_until_ready(fj.simulate(sc))
        walls.append(time.perf_counter() - t0)
    wall = statistics.median(walls)
    out = {"first_call_s": first, "compile_s": max(first - wall, 0.0), "wall_s": wall, "wall_all_s": walls,
           "num_steps": int(tr.stats["num_steps"]), "final_position_m": np.asarray(tr.p[-1, 0]).tolist()}
    if tr.mass_kg is not None:
        out.update(ticks=int(tr.thrust_on_time_s.shape[0]),
                   firings=int(np.count_nonzero(np.asarray(tr.thrust_on_time_s) > 0)),
                   propellant_g=float(tr.mass_kg[0, 0] - tr.mass_kg[-1, 0]) * 1e3)
    return out


def monte_carlo_run(sc, samples: int, chunk: int, stepping: str) -> dict:
    import formation_jax as fj

    chunk = min(chunk, samples)
    t0 = time.perf_counter()
    fj.monte_carlo(sc, samples=chunk, chunk=chunk, stepping=stepping, progress=False)
    first = time.perf_counter() - t0
    c0, t0 = time.process_time(), time.perf_counter()
    mc = fj.monte_carlo(sc, samples=samples, chunk=chunk, stepping=stepping, progress=False)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    one_chunk = wall * chunk / samples
    out = {"samples": samples, "chunk": chunk, "stepping": mc.stepping, "first_call_s": first,
           "compile_s": max(first - one_chunk, 0.0), "wall_s": wall, "cpu_s": cpu, "s_per_sample": wall / samples,
           "num_steps_mean": float(np.mean(mc.num_steps)), "failures": int(np.sum(mc.status != 0)),
           "final_position_m_first": mc.final_position_m[:4, 0].tolist()}
    if mc.propellant_kg is not None:
        out["propellant_g_mean"] = float(np.nanmean(mc.propellant_kg[:, 0])) * 1e3
    return out


def command_runs(dicts: dict[str, dict], samples: int, chunk: int, timeout_s: float) -> list[dict]:
    from _common import usable_cpu_count

    from formation_jax._io.toml_writer import dumps

    devices = usable_cpu_count() or 1  # the command's default: one CPU device per usable core
    chunk = -(-min(chunk, samples) // devices)  # its --chunk is per device: the same batch as in-process
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for name, data in dicts.items():
            path = Path(d) / f"{name}.toml"
            path.write_text(dumps(data))
            cache = os.path.join(d, f"cache-{name}")
            argv = [sys.executable, "-m", "formation_jax", "montecarlo", str(path), "--out", f"{name}.npz",
                    "--samples", str(samples), "--chunk", str(chunk), "--no-plots", "--no-progress"]
            env = {**os.environ, "FORMATION_JAX_CACHE_DIR": cache}
            env.pop("XLA_FLAGS", None)
            walls, error = [], None
            for _ in range(2):  # cold, then warm
                t0 = time.perf_counter()
                try:
                    r = subprocess.run(argv, cwd=d, env=env, capture_output=True, text=True, timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    error = f"over the {timeout_s:g} s timeout"
                    break
                walls.append(time.perf_counter() - t0)
                if r.returncode != 0:
                    error = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit status {r.returncode}"
                    break
            if error:
                rows.append({"loop": name, "samples": samples, "chunk": chunk, "error": error})
                print(f"  command, {name}: {error}", flush=True)
                continue
            rows.append({"loop": name, "samples": samples, "chunk": chunk, "devices": devices, "cold_s": walls[0],
                         "warm_s": walls[1]})
            print(f"  command, {name}: cold {walls[0]:.1f} s, warm {walls[1]:.1f} s", flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# Basilisk (optional, --basilisk PYTHON: an interpreter with the bsk package)

# One spacecraft (20 kg, the seed's inertia) on the seed orbit with point-mass gravity, six 50 mN thrusters 5 cm off
# the faces' centres (thrusterDynamicEffector; forceTorqueThrForceMapping needs a full-rank force-and-torque map)
# commanded by a 1 Hz FSW task, forceTorqueThrForceMapping then thrFiringSchmitt (20 ms minimum on-time), from a
# constant body force request that fires several thrusters part of every period; fixed-step RK4 at the dynamics
# task's step. Arguments: the dynamics step [s] and the duration [s]; prints one JSON line.
BASILISK_SCRIPT = r'''
import json
import sys
import time
import numpy as np
from Basilisk.architecture import messaging
from Basilisk.fswAlgorithms import forceTorqueThrForceMapping, thrFiringSchmitt
from Basilisk.simulation import spacecraft, thrusterDynamicEffector
from Basilisk.utilities import SimulationBaseClass, macros, orbitalMotion, simIncludeGravBody, simIncludeThruster

dyn_dt, duration = float(sys.argv[1]), float(sys.argv[2])
AXES = [[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]
t_build = time.perf_counter()
sim = SimulationBaseClass.SimBaseClass()
sim.CreateNewProcess("dyn", 10).addTask(sim.CreateNewTask("dynTask", macros.sec2nano(dyn_dt)))
sim.CreateNewProcess("fsw", 5).addTask(sim.CreateNewTask("fswTask", macros.sec2nano(1.0)))
sc = spacecraft.Spacecraft()
sc.ModelTag = "follower"
sc.hub.mHub = 20.0
sc.hub.IHubPntBc_B = [[0.06, 0, 0], [0, 0.06, 0], [0, 0, 0.003]]
sim.AddModelToTask("dynTask", sc)
grav = simIncludeGravBody.gravBodyFactory()
earth = grav.createEarth()
earth.isCentralBody = True
grav.addBodiesTo(sc)
oe = orbitalMotion.ClassicElements()
rp, e = 6378137.0 + 250e3, 0.2
oe.a, oe.e, oe.i, oe.Omega, oe.omega, oe.f = rp / (1 - e), e, 10 * macros.D2R, 0.0, 0.0, 0.0
rN, vN = orbitalMotion.elem2rv(earth.mu, oe)
sc.hub.r_CN_NInit, sc.hub.v_CN_NInit = rN, vN
thr = thrusterDynamicEffector.ThrusterDynamicEffector()
fac = simIncludeThruster.thrusterFactory()
for j, d in enumerate(AXES):  # on the faces, 5 cm off centre: forceTorqueThrForceMapping needs a full-rank map
    r = [-0.25 * c for c in d]
    r[(j // 2 + 1) % 3] += 0.05
    fac.create("MOOG_Monarc_1", r, d, MaxThrust=0.05, steadyIsp=70.0, MinOnTime=0.02)
fac.addToSpacecraft("thrusters", thr, sc)
sim.AddModelToTask("dynTask", thr)
cfg = fac.getConfigMessage()
veh = messaging.VehicleConfigMsgPayload()
veh.ISCPntB_B = [0.06, 0, 0, 0, 0.06, 0, 0, 0, 0.003]
veh_msg = messaging.VehicleConfigMsg().write(veh)
fcmd = messaging.CmdForceBodyMsgPayload()
fcmd.forceRequestBody = [0.012, -0.031, 0.004]  # a partial duty cycle on three thrusters every tick
f_msg = messaging.CmdForceBodyMsg().write(fcmd)
t_msg = messaging.CmdTorqueBodyMsg().write(messaging.CmdTorqueBodyMsgPayload())
fmap = forceTorqueThrForceMapping.forceTorqueThrForceMapping()
fmap.ModelTag = "forceMapping"
fmap.cmdForceInMsg.subscribeTo(f_msg)
fmap.cmdTorqueInMsg.subscribeTo(t_msg)
fmap.thrConfigInMsg.subscribeTo(cfg)
fmap.vehConfigInMsg.subscribeTo(veh_msg)
sim.AddModelToTask("fswTask", fmap)
fire = thrFiringSchmitt.thrFiringSchmitt()
fire.ModelTag = "schmitt"
fire.thrMinFireTime, fire.level_on, fire.level_off, fire.baseThrustState = 0.02, 0.75, 0.25, 0
fire.thrConfInMsg.subscribeTo(cfg)
fire.thrForceInMsg.subscribeTo(fmap.thrForceCmdOutMsg)
sim.AddModelToTask("fswTask", fire)
thr.cmdsInMsg.subscribeTo(fire.onTimeOutMsg)
log = sc.scStateOutMsg.recorder(macros.sec2nano(60.0))
sim.AddModelToTask("dynTask", log)
sim.InitializeSimulation()
build = time.perf_counter() - t_build
sim.ConfigureStopTime(macros.sec2nano(duration))
t0 = time.perf_counter()
sim.ExecuteSimulation()
wall = time.perf_counter() - t0
r = np.asarray(log.r_BN_N)
print(json.dumps({"dyn_dt_s": dyn_dt, "duration_s": duration, "wall_s": wall, "build_s": build,
                  "dyn_steps": int(round(duration / dyn_dt)), "outputs": int(r.shape[0]),
                  "dr_m": float(np.linalg.norm(r[-1] - np.asarray(rN)))}))
'''


def basilisk_runs(python: str, duration_s: float, steps: list[float]) -> list[dict]:
    version = subprocess.run([python, "-c", "import importlib.metadata as m; print(m.version('bsk'))"],
                             capture_output=True, text=True).stdout.strip() or None
    rows = []
    for dt in steps:
        r = subprocess.run([python, "-c", BASILISK_SCRIPT, str(dt), str(duration_s)], capture_output=True, text=True)
        if r.returncode != 0:
            rows.append({"dyn_dt_s": dt, "error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "failed"})
            continue
        rows.append({**json.loads(r.stdout.strip().splitlines()[-1]), "bsk": version})
        print(f"  Basilisk, dynamics step {dt:g} s: {rows[-1]['wall_s']:.2f} s", flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# Report


def machine_info() -> dict:
    import jax
    from _common import git_commit, usable_cpu_count
    from _common import package_version as version

    model = None
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), None)
    except (OSError, subprocess.CalledProcessError):
        pass
    return {"cpu_model": model, "cpu_count": os.cpu_count(), "usable_cpus": usable_cpu_count(),
            "jax_backend": jax.default_backend(), "platform": platform.platform(), "python": platform.python_version(),
            "jax": version("jax"), "diffrax": version("diffrax"), "equinox": version("equinox"),
            "numpy": version("numpy"), "scipy": version("scipy"), "load_average": list(os.getloadavg()),
            "git_commit": git_commit()}


def _f(x, digits=3):
    if x is None:
        return "-"
    if abs(x) >= 10 ** (digits - 1):
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def report(res: dict) -> list[str]:
    s, m = res["settings"], res["machine"]
    orbits = s["orbits"]
    lines = [
        f"formation_jax flight software: seed tuning example, 20 kg follower, {s['duration_s']:g} s "
        f"({orbits:.3f} orbit), rtol = atol = {s['rtol']:g}, outputs every {s['output_step_s']:g} s",
        f"machine: {m['cpu_model']}, {m['usable_cpus']} usable CPUs (load average {m['load_average'][0]:.2f} at "
        f"start), jax {m['jax']}, diffrax {m['diffrax']}",
        "",
        "One run (fj.simulate; scipy: one solve_ivp call)",
    ]
    head = f"{'loop':<34} {'compile s':>9} {'warm s':>9} {'ms/orbit':>9} {'vs cont.':>9} {'vs scipy':>9} {'steps':>7}"
    lines += [head, "-" * len(head)]
    cont, sp = res["simulate"]["continuous"], res["scipy"]
    for name, label in (("flight", "1 Hz loop, thrusters + wheels"), ("continuous", "continuous")):
        r = res["simulate"][name]
        lines.append(f"{label:<34} {r['compile_s']:>9.1f} {_f(r['wall_s']):>9} {_f(r['wall_s'] / orbits * 1e3):>9} "
                     f"{r['wall_s'] / cont['wall_s']:>8.1f}x {r['wall_s'] / sp['wall_s']:>8.3g}x {r['num_steps']:>7}")
    lines.append(f"{'continuous, scipy RK45 (numpy)':<34} {'-':>9} {_f(sp['wall_s']):>9} "
                 f"{_f(sp['wall_s'] / orbits * 1e3):>9} {sp['wall_s'] / cont['wall_s']:>8.1f}x {1:>8}x "
                 f"{sp['accepted_steps']:>7}")
    fl = res["simulate"]["flight"]
    lines.append(f"1 Hz loop: {fl['ticks']} ticks, {fl['firings']} firings, {fl['propellant_g']:.1f} g of propellant; "
                 f"scipy vs formation_jax (continuous): |dp| at the end = {res['scipy_vs_jax_dp_m']:.2e} m "
                 f"(nfev {sp['nfev']})")
    lines += ["", "Monte Carlo (fj.monte_carlo, one CPU device, the same drawn samples)"]
    head = (f"{'loop':<34} {'stepping':<11} {'samples':>7} {'chunk':>5} {'compile s':>9} {'wall s':>8} "
            f"{'s/sample-orbit':>14} {'vs cont.':>9} {'steps':>7} {'fail':>4}")
    lines += [head, "-" * len(head)]
    base = next(r for r in res["montecarlo"] if r["loop"] == "continuous" and r["stepping"] == "independent")
    for r in res["montecarlo"]:
        label = "1 Hz loop, thrusters + wheels" if r["loop"] == "flight" else "continuous"
        per = r["s_per_sample"] / orbits
        lines.append(f"{label:<34} {r['stepping']:<11} {r['samples']:>7} {r['chunk']:>5} {r['compile_s']:>9.1f} "
                     f"{_f(r['wall_s']):>8} {_f(per, 3):>14} {r['s_per_sample'] / base['s_per_sample']:>8.1f}x "
                     f"{r['num_steps_mean']:>7.0f} {r['failures']:>4}")
    if res.get("commands"):
        lines += ["", "The whole command: python -m formation_jax montecarlo FILE.toml --samples N --chunk C "
                      "--no-plots --no-progress (a CPU device per usable core, C per device, the default stepping), "
                      "cold and warm"]
        head = f"{'loop':<34} {'samples':>7} {'devices':>7} {'chunk':>5} {'cold s':>8} {'warm s':>8}"
        lines += [head, "-" * len(head)]
        for r in res["commands"]:
            label = "1 Hz loop, thrusters + wheels" if r["loop"] == "flight" else "continuous"
            if "error" in r:
                lines.append(f"{label:<34} {r['samples']:>7}  ERROR: {r['error']}")
                continue
            lines.append(f"{label:<34} {r['samples']:>7} {r['devices']:>7} {r['chunk']:>5} {r['cold_s']:>8.1f} "
                         f"{r['warm_s']:>8.1f}")
    if res.get("basilisk"):
        b = [r for r in res["basilisk"] if "error" not in r]
        lines += ["", f"Basilisk {b[0]['bsk'] if b else ''}: one spacecraft, point-mass gravity, six thrusters, "
                      "a 1 Hz FSW task (forceTorqueThrForceMapping, thrFiringSchmitt), fixed-step RK4"]
        head = f"{'dynamics step s':<16} {'steps':>9} {'wall s':>8} {'ms/orbit':>9} {'vs fj 1 Hz':>10}"
        lines += [head, "-" * len(head)]
        for r in res["basilisk"]:
            if "error" in r:
                lines.append(f"{r['dyn_dt_s']:<16g} ERROR: {r['error']}")
                continue
            lines.append(f"{r['dyn_dt_s']:<16g} {r['dyn_steps']:>9} {_f(r['wall_s']):>8} "
                         f"{_f(r['wall_s'] / orbits * 1e3):>9} {r['wall_s'] / fl['wall_s']:>9.2f}x")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="8 samples, 3 repeats (a smoke run)")
    ap.add_argument("--samples", type=int, default=64, help="Monte Carlo samples (default 64)")
    ap.add_argument("--chunk", type=int, default=16, help="samples per compiled batch (default 16)")
    ap.add_argument("--repeats", type=int, default=5, help="warm fj.simulate calls, median (default 5)")
    ap.add_argument("--duration", type=float, default=7500.0, help="simulated time [s] (default 7500, one orbit)")
    ap.add_argument("--rtol", type=float, default=1e-8, help="rtol = atol (default 1e-8)")
    ap.add_argument("--output-step", type=float, default=60.0, help="output step [s] (default 60)")
    ap.add_argument("--no-commands", action="store_true", help="skip the whole-command runs")
    ap.add_argument("--command-timeout", type=float, default=1200.0, help="per command run [s] (default 1200)")
    ap.add_argument("--basilisk", metavar="PYTHON", default=None,
                    help="also time a comparable Basilisk run with this interpreter (one with the bsk package)")
    ap.add_argument("--basilisk-steps", default="0.1,0.01", help="Basilisk dynamics steps [s] (default 0.1,0.01)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.samples, args.chunk, args.repeats = min(args.samples, 8), min(args.chunk, 8), min(args.repeats, 3)

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    jax.config.update("jax_enable_x64", True)
    from _common import write_results

    import formation_jax as fj

    info = machine_info()
    dicts = scenario_dicts(args.duration, args.rtol, args.output_step, args.samples)
    scs = {k: fj.scenario_from_dict(copy.deepcopy(v), f"<{k}>") for k, v in dicts.items()}
    o = scs["continuous"].orbit
    period = 2 * np.pi * np.sqrt(float(o.semi_major_axis_m) ** 3 / 3.986004418e14)
    settings = {"duration_s": args.duration, "orbit_period_s": period, "orbits": args.duration / period,
                "rtol": args.rtol, "output_step_s": args.output_step, "samples": args.samples, "chunk": args.chunk,
                "repeats": args.repeats, "dispersion": DISPERSION, "quick": args.quick,
                "scenario": "examples/seed_tuning.toml, 20 kg follower, J2 and drag off, Keplerian leader"}
    res = {"benchmark": "flight software (benchmarks/flight_software.py)", "machine": info, "settings": settings,
           "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if argv is None else argv}

    print("scipy RK45, continuous loop ...", flush=True)
    res["scipy"] = scipy_run(scs["continuous"], args.rtol, max(1, min(args.repeats, 3)))
    res["simulate"] = {}
    for name in ("continuous", "flight"):
        print(f"fj.simulate, {name} ...", flush=True)
        res["simulate"][name] = simulate_run(scs[name], args.repeats)
    res["scipy_vs_jax_dp_m"] = float(np.linalg.norm(np.subtract(res["scipy"]["final_position_m"],
                                                                res["simulate"]["continuous"]["final_position_m"])))
    res["montecarlo"] = []
    for name, stepping in (("continuous", "independent"), ("continuous", "shared"), ("flight", "independent")):
        print(f"fj.monte_carlo, {name}, {stepping}, {args.samples} samples ...", flush=True)
        res["montecarlo"].append({"loop": name, **monte_carlo_run(scs[name], args.samples, args.chunk, stepping)})
    if not args.no_commands:
        print("the whole command ...", flush=True)
        res["commands"] = command_runs(dicts, args.samples, args.chunk, args.command_timeout)
    if args.basilisk:
        print("Basilisk ...", flush=True)
        res["basilisk"] = basilisk_runs(args.basilisk, args.duration,
                                        [float(x) for x in args.basilisk_steps.split(",") if x.strip()])
    lines = report(res)
    print()
    print("\n".join(lines))
    res["table"] = lines
    write_results(args.out, res)
    return 1 if any(r["failures"] for r in res["montecarlo"]) else 0


if __name__ == "__main__":
    sys.exit(main())
