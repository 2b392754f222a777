"""The ``formation-jax`` command (also ``python -m formation_jax``)."""

from __future__ import annotations

import argparse
import os
import sys
import time

from .._io.atomic import atomic_open
from . import early
from . import montecarlo as _cli_montecarlo
from .errors import CommandError


def _enable_x64() -> None:
    import jax

    jax.config.update("jax_enable_x64", True)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="formation-jax",
        description="Differentiable 6DOF leader-follower spacecraft formation simulation (JAX).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sim = sub.add_parser(
        "simulate",
        help="simulate a scenario file and write the trajectory CSV and figures",
        description=(
            "Integrate the 6DOF relative model of every follower of SCENARIO (default: the built-in seed "
            "scenario of Svendsen et al. Sec. 4) and write the trajectory CSV (one row per follower per "
            "output time) and three figures: relative position/velocity, relative attitude/angular velocity and "
            "the relative orbital elements with the passive-safety margin."
        ),
    )
    sim.add_argument("scenario", nargs="?", default=None,
                     help="scenario TOML file (default: the built-in seed scenario)")
    sim.add_argument("--out", default="trajectory.csv", metavar="FILE.csv",
                     help="trajectory CSV to write (default: ./trajectory.csv)")
    sim.add_argument("--plots", default=".", metavar="DIR",
                     help="folder for the figures (default: the working folder)")
    sim.add_argument("--oem", default=None, metavar="FILE.oem",
                     help="also write the ECI states as a CCSDS OEM (one segment per spacecraft, EME2000, epochs "
                          "from orbit.epoch)")
    sim.add_argument("--oem-dir", default=None, metavar="DIR",
                     help="also write the same states as standard single-object CCSDS OEMs, one per spacecraft: "
                          "DIR/leader.oem, DIR/follower-0.oem, ... (DIR created if missing)")
    sim.add_argument("--aem", default=None, metavar="FILE.aem",
                     help="also write the inertial attitudes as a CCSDS AEM (504.0-B-2, version 2.0; one segment per "
                          "spacecraft): quaternions Q1 Q2 Q3 QC (scalar last) of the rotation from EME2000 "
                          "(REF_FRAME_A) to the body (REF_FRAME_B = SC_BODY_1)")
    sim.add_argument("--aem-dir", default=None, metavar="DIR",
                     help="also write the attitudes as single-object AEMs, one per spacecraft: DIR/leader.aem, "
                          "DIR/follower-0.aem, ... (DIR created if missing)")
    sim.add_argument("--actuators", default=None, metavar="FILE.csv",
                     help="also write the flight software's ticks (needs [control] period_s): per follower and tick "
                          "the commanded force, each thruster's on-time, the mass and the wheel speeds; with figures, "
                          "also flight_software.png (firings, propellant and delta-v, wheel speeds)")
    sim.add_argument("--no-plots", action="store_true", help="do not write figures")
    sim.add_argument("--progress", action="store_true",
                     help="show a progress bar over the simulated time (off by default: most runs take "
                          "milliseconds once compiled, and a program with the bar cannot be cached)")
    sim.add_argument("--no-progress", action="store_true", help="no progress bar (the default)")
    sim.add_argument("--max-steps", type=int, default=None,
                     help="solver step limit (default: the scenario's simulation.max_steps)")
    tune = sub.add_parser(
        "tune",
        help="tune the controller gains of a scenario by gradient descent on the tracking cost",
        description=(
            "Minimise the tracking cost J of SCENARIO's [control] section over its gains kp, kd with Adam on "
            "log-gains (settings from [tuning]), print J at each step, write the tuned scenario (same schema, new "
            "gains) and end with the J of the written gains."
        ),
    )
    tune.add_argument("scenario", help="scenario TOML file with [control] (and optionally [tuning]) sections")
    tune.add_argument("--out", required=True, metavar="TUNED.toml", help="tuned scenario file to write")
    tune.add_argument("--steps", type=int, default=None, help="optimisation steps (default: tuning.steps)")
    tune.add_argument("--learning-rate", type=float, default=None,
                      help="Adam learning rate on log-gains (default: tuning.learning_rate)")
    tune.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    cost = sub.add_parser(
        "cost",
        help="print the tracking cost J of a scenario's controller",
        description="Integrate SCENARIO with its controller over tuning.horizon_s and print the tracking cost J "
                    "(the last number of the output).",
    )
    cost.add_argument("scenario", help="scenario TOML file with a [control] section")
    _cli_montecarlo.add_parser(sub)
    for p in sub.choices.values():
        p.add_argument("--no-cache", action="store_true",
                       help="do not use the persistent compilation cache (default: on, in $FORMATION_JAX_CACHE_DIR, "
                            "else $XDG_CACHE_HOME/formation-jax or ~/.cache/formation-jax; "
                            "FORMATION_JAX_CACHE_DIR=off turns it off too)")
    return parser


def _simulate(args) -> int:
    from .._scenario import load_scenario
    from .._solve.simulate import simulate

    scenario = load_scenario(args.scenario)
    if args.max_steps is not None and args.max_steps <= 0:
        raise CommandError("--max-steps must be > 0")
    if args.actuators is not None and (scenario.flight is None or not scenario.flight.sampled):
        raise CommandError(f"--actuators: {args.scenario or 'the seed scenario'} has no control ticks: give "
                           "[control] period_s (sampled control)")
    _check_outputs(args, scenario.followers.count)
    if not args.no_plots:  # the figure processes import matplotlib while this one solves
        from ..plots._process import start_for_command

        kinds = early.FIGURES["simulate"]  # the figures below, in their order
        start_for_command(args, early.usable_cores(), len(kinds)).prepare(kinds, scenario.followers.count)
    progress = None
    if args.progress and not args.no_progress:  # simulated seconds and orbits
        import math

        from .._orbit.kepler import mean_motion
        from .._solve.progress import SimulatedTimeProgressMeter

        progress = SimulatedTimeProgressMeter(
            duration_s=float(scenario.simulation.duration_s),
            period_s=2.0 * math.pi / float(mean_motion(scenario.orbit.semi_major_axis_m)))
    t0 = time.perf_counter()
    # throw=False: the result code is read below (a program without error callbacks can be cached)
    traj = simulate(scenario, progress_meter=progress, max_steps=args.max_steps, throw=False)
    traj.p.block_until_ready()
    elapsed = time.perf_counter() - t0
    # never write a trajectory that is not finite or has a follower below the Earth's surface
    import numpy as np

    from .._constants import R_EARTH

    source = args.scenario if args.scenario is not None else "<built-in seed scenario>"
    if int(traj.result) != 0:
        from .._solve.ode import MAX_STEPS_REACHED

        if int(traj.result) == MAX_STEPS_REACHED:
            raise CommandError(f"{source}: the solver reached its step limit before the end of the simulation; "
                               "raise simulation.max_steps in the scenario (or --max-steps), or loosen rtol/atol "
                               "(no CSV written)")
        raise CommandError(f"{source}: the solver failed (diffrax result code {int(traj.result)}; no CSV written)")
    t_s = np.asarray(traj.t)
    finite = np.isfinite(t_s) & np.isfinite(np.asarray(traj.nu)) & np.all(np.isfinite(np.asarray(traj.r_l)), axis=-1)
    finite = finite[:, None] & np.all([np.all(np.isfinite(np.asarray(x)), axis=-1)
                                       for x in (traj.p, traj.v, traj.q, traj.w)], axis=0)
    if not finite.all():
        k, i = np.argwhere(~finite)[0]
        raise CommandError(f"{source}: the simulation of followers[{i}] is not finite from t = {t_s[k]:g} s "
                           "(no CSV written)")
    r_f = traj.follower_radius()  # (T, n)
    if np.any(r_f < R_EARTH):
        k, i = np.argwhere(r_f < R_EARTH)[0]
        raise CommandError(f"{source}: followers[{i}] is below the Earth's surface at t = {t_s[k]:g} s "
                           f"(altitude {(r_f[k, i] - R_EARTH) / 1e3:.3f} km; no CSV written)")
    drawing = None
    if not args.no_plots:  # drawn by the figure processes while the files are written
        from ..plots._process import of_command
        from ..plots.roe import roe_figures
        from ..plots.trajectory import trajectory_figures

        ctl = scenario.control
        targets = {} if ctl is None else {"target_position": ctl.position_m, "target_attitude": ctl.attitude}
        figures = trajectory_figures(traj, args.plots, **targets) + roe_figures(scenario, traj, args.plots)
        drawing = figures, of_command(args).submit(figures)
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    traj.to_csv(args.out)
    steps = int(traj.stats["num_steps"])
    print(f"simulated {traj.num_followers} follower(s) over {float(scenario.simulation.duration_s):g} s "
          f"in {elapsed:.1f} s ({steps} steps)")
    for line in traj.closest_approach_lines():
        print(line)
    print(f"wrote trajectory CSV: {os.path.abspath(args.out)}")
    comments = [f"formation-jax simulate {source}"]
    if args.oem is not None:
        os.makedirs(os.path.dirname(os.path.abspath(args.oem)), exist_ok=True)
        traj.to_oem(args.oem, scenario.orbit.epoch, comments=comments)
        print(f"wrote CCSDS OEM: {os.path.abspath(args.oem)}")
    if args.oem_dir is not None:
        paths = traj.to_oems(args.oem_dir, scenario.orbit.epoch, comments=comments)
        print(f"wrote CCSDS OEM per spacecraft: {os.path.abspath(args.oem_dir)} ({len(paths)} files)")
    if args.aem is not None:
        os.makedirs(os.path.dirname(os.path.abspath(args.aem)), exist_ok=True)
        traj.to_aem(args.aem, scenario.orbit.epoch, comments=comments)
        print(f"wrote CCSDS AEM: {os.path.abspath(args.aem)}")
    if args.aem_dir is not None:
        paths = traj.to_aems(args.aem_dir, scenario.orbit.epoch, comments=comments)
        print(f"wrote CCSDS AEM per spacecraft: {os.path.abspath(args.aem_dir)} ({len(paths)} files)")
    if args.actuators is not None:
        os.makedirs(os.path.dirname(os.path.abspath(args.actuators)), exist_ok=True)
        traj.to_actuators_csv(args.actuators)
        print(f"wrote actuators CSV: {os.path.abspath(args.actuators)}")
    if drawing is not None:
        for path in of_command(args).collect(*drawing):
            print(f"wrote figure: {os.path.abspath(path)}")
    if not args.no_plots and scenario.flight is not None and scenario.flight.sampled:
        from ..plots.trajectory import FIG_FLIGHT, flight_figure, write_figures

        for path in write_figures([(*flight_figure(traj, float(scenario.flight.latency_s)),
                                    os.path.join(args.plots, FIG_FLIGHT))]):
            print(f"wrote figure: {os.path.abspath(path)}")
    return 0


def _check_outputs(args, num_followers: int) -> None:
    """Refuse, before the solve, output paths that cannot be written or that two options would both write: a file
    option naming a directory, a directory option naming a file, the same file twice."""
    from .._io.oem import _directory

    names = ["leader", *(f"follower-{k}" for k in range(num_followers))]
    written: dict[str, str] = {}

    def claim(path: str, option: str) -> None:
        key = os.path.normcase(os.path.abspath(path))
        if key in written:
            raise CommandError(f"{option} and {written[key]} would both write {path}")
        written[key] = option

    claim(args.out, "--out")
    for option, path in (("--oem", args.oem), ("--aem", args.aem), ("--actuators", args.actuators)):
        if path is not None:
            if os.path.isdir(path):
                raise CommandError(f"{option} {path}: is a directory, not a file")
            claim(path, option)
    for option, folder, suffix in (("--oem-dir", args.oem_dir, ".oem"), ("--aem-dir", args.aem_dir, ".aem")):
        if folder is None:
            continue
        try:
            _directory(folder)
        except ValueError as err:
            raise CommandError(f"{option}: {err}") from None
        for name in names:
            claim(os.path.join(folder, name + suffix), option)


def _require_control(scenario, path):
    if scenario.control is None:
        raise CommandError(f'{path}: control: a [control] section with kind = "pd" or "passivity" is required')


def _cost(args) -> int:
    from .._campaigns.cost import tracking_cost_program
    from .._scenario import load_scenario

    scenario = load_scenario(args.scenario)
    _require_control(scenario, args.scenario)
    J = float(tracking_cost_program(scenario))
    _require_finite_cost(J, args.scenario, "")
    horizon = float(scenario.tuning.horizon_s) if scenario.tuning is not None else 3000.0
    print(f"tracking cost over {horizon:g} s: J = {J!r}")
    return 0


def _require_finite_cost(J: float, source, where: str) -> None:
    """A failed solve gives a NaN cost where equinox's checks are NaN outputs (the cached command)."""
    import math

    if not math.isfinite(J):
        raise CommandError(f"{source}: the tracking cost is not finite{where}: the solve failed (for instance "
                           "the solver's step limit: raise simulation.max_steps, loosen rtol/atol, or lower "
                           "tuning.learning_rate)")


def _tune(args) -> int:
    import tomllib

    import numpy as np

    from .._campaigns.tuning import tune
    from .._io.toml_writer import dumps
    from .._scenario import load_scenario

    scenario = load_scenario(args.scenario)
    _require_control(scenario, args.scenario)
    if args.steps is not None and args.steps < 0:
        raise CommandError("--steps must be >= 0")
    if args.learning_rate is not None and not args.learning_rate > 0:
        raise CommandError("--learning-rate must be > 0")

    def report(k, J):
        _require_finite_cost(J, args.scenario, f" at step {k}")
        print(f"step {k:4d}  J = {J!r}", flush=True)

    tuned, history = tune(scenario, steps=args.steps, learning_rate=args.learning_rate,
                          progress=not args.no_progress, callback=report)
    _require_finite_cost(history[-1], args.scenario, " with the tuned gains")
    with open(args.scenario, "rb") as fh:
        data = tomllib.load(fh)
    data["control"]["kp"] = [float(x) for x in np.asarray(tuned.control.kp)]
    data["control"]["kd"] = [float(x) for x in np.asarray(tuned.control.kd)]
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    with atomic_open(args.out, "w") as fh:
        fh.write(dumps(data, header=f"Tuned by formation-jax tune from {os.path.basename(args.scenario)}: "
                                    f"J {history[0]!r} -> {history[-1]!r}"))
    print(f"wrote tuned scenario: {os.path.abspath(args.out)}")
    print(f"initial J = {history[0]!r}; tuned J = {history[-1]!r}")
    print(f"J = {history[-1]!r}")
    return 0


def main(argv: list[str] | None = None, *, own_process: bool = False) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status. ``own_process``: the
    process is the command's own (:func:`command`), so the command may also change process-wide settings, such as
    its scheduling priority once only its figures are left to wait for."""
    parser = _build_parser()
    args = parser.parse_args(argv)
    args.own_process = own_process
    if args.command is None:
        parser.print_help()
        return 2
    _enable_x64()
    from .._cache import checks_are_nan, checks_without_callbacks, enable_compilation_cache, keep_bytecode
    from .._programs import enable_program_cache

    # the cache, and (only with it: its one purpose) equinox's checks without host callbacks; the traced programs
    # are then kept too (formation_jax._programs), and bytecode where Python writes none beside the sources
    cache = None if getattr(args, "no_cache", False) else enable_compilation_cache()
    restore_bytecode = keep_bytecode(cache)
    if cache is not None and args.command in ("simulate", "montecarlo", "tune", "cost"):
        checks_without_callbacks()  # every one of them reads its failures from the results (codes, a finite J)
        if checks_are_nan():
            enable_program_cache(cache)
    args.cache_dir, args.figure_process = cache, None  # the figure processes: formation_jax.plots._process
    try:
        return _run(parser, args)
    finally:
        enable_program_cache(None)
        early.release()  # figure processes started for this command and never taken over: it failed first
        if args.figure_process is not None:
            args.figure_process.close()
        if restore_bytecode is not None:
            restore_bytecode()


def command() -> None:
    """The console entry point (``formation-jax``, ``python -m formation_jax``): :func:`main`, then the process ends
    without the interpreter's teardown. Every file is written and closed, the figure processes are stopped and the
    worker threads joined when :func:`main` returns; what is left is freeing the runtime's memory and destroying the
    JAX client, 0.5 to 0.8 s after a 65536-sample campaign on 2 cores (``docs/commands.md``, "Exit"). Exceptions
    that escape :func:`main` (a bug) take the normal path, with their traceback."""
    code = main(own_process=True)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can reach it
            pass
    os._exit(code)


def _run(parser, args) -> int:
    from .._scenario import ScenarioError

    try:
        if args.command == "simulate":
            return _simulate(args)
        if args.command == "tune":
            return _tune(args)
        if args.command == "cost":
            return _cost(args)
        if args.command == "montecarlo":
            return _cli_montecarlo.run(args)
        parser.error(f"unknown command {args.command}")
    except (ScenarioError, CommandError) as err:
        print(f"formation-jax: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"formation-jax: error: {err}", file=sys.stderr)
        return 1
    except Exception as err:  # solver failures surface from jit as runtime errors
        msg = str(err).strip().splitlines()
        first = next((m for m in msg if m.strip() and "traceback" not in m.lower()), type(err).__name__)
        if "maximum number of solver steps" in str(err).lower() or "max_steps" in str(err):
            first = ("the solver reached its step limit before the end of the simulation; raise "
                     "simulation.max_steps in the scenario (or --max-steps), or loosen rtol/atol")
        source = getattr(args, "scenario", None) or "<built-in seed scenario>"
        print(f"formation-jax: error: {source}: {first}", file=sys.stderr)
        return 1
    return 0
