"""The ``formation-jax montecarlo`` command: a batch Monte Carlo of a scenario's ``[montecarlo]`` dispersions."""

from __future__ import annotations

import argparse
import os
import time

from .early import FIGURES, usable_cores


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``montecarlo`` subcommand to ``subparsers`` (from ``ArgumentParser.add_subparsers``)."""
    mc = subparsers.add_parser(
        "montecarlo",
        help="run a batch Monte Carlo of a scenario's [montecarlo] dispersions and write an .npz and figures",
        description=(
            "Draw the dispersed samples of SCENARIO's [montecarlo] section (sample k from fold_in(key(seed), k)), "
            "integrate them in chunks sharded over every device, and write an .npz with the drawn inputs, final "
            "states, minimum separations and status of every sample and the position-error statistics over time; "
            "print a summary and write two figures (dispersion envelopes, final-position scatter in LVLH). "
            "The same command gives the same file. Each finished chunk is kept in a checkpoint folder beside "
            "--out (FILE.npz.partial) until the file is written: the same command run again after a crash or a "
            "kill resumes from the finished chunks and writes the same bytes as an uninterrupted run."
        ),
    )
    mc.add_argument("scenario", help="scenario TOML file with a [montecarlo] section")
    mc.add_argument("--out", required=True, metavar="FILE.npz", help="results file to write")
    mc.add_argument("--samples", type=int, default=None, help="number of samples (default: montecarlo.samples)")
    mc.add_argument("--seed", type=int, default=None, help="random seed (default: montecarlo.seed)")
    mc.add_argument("--chunk", type=int, default=None,
                    help="samples per device in one compiled batch (default 2048, whatever --samples); bounds device "
                         "memory")
    mc.add_argument("--stepping", choices=("auto", "independent", "shared"), default="auto",
                    help="shared: one step size per group of --group samples, error norm the maximum over them "
                         "(about 3x faster, equal to tolerance); independent: every sample keeps its own adaptive "
                         "steps; auto (default): shared wherever the scenario allows it (the relative model with a "
                         "Keplerian leader), else independent")
    mc.add_argument("--group", type=int, default=None,
                    help="with shared stepping: samples per shared step sequence (default 512, or --chunk if "
                         "smaller)")
    mc.add_argument("--max-steps", type=int, default=None,
                    help="solver step limit per sample (default: the scenario's simulation.max_steps)")
    mc.add_argument("--checkpoint", default=None, metavar="DIR",
                    help="folder for the finished chunks (default: FILE.npz.partial beside --out); removed once "
                         "--out is written")
    mc.add_argument("--no-checkpoint", action="store_true", help="keep finished chunks in memory only")
    mc.add_argument("--restart", action="store_true",
                    help="discard a checkpoint of a different campaign (changed scenario or options) and start afresh")
    mc.add_argument("--plots", default=".", metavar="DIR", help="folder for the figures (default: the working folder)")
    mc.add_argument("--no-plots", action="store_true", help="do not write figures")
    mc.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    mc.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                    help="JAX CPU devices to shard the samples over (default: one per usable core, the CPU affinity "
                         "mask; an XLA_FLAGS that sets xla_force_host_platform_device_count is kept)")
    mc.add_argument("--distributed", action="store_true",
                    help="call jax.distributed.initialize() first (multi-host: run the same command on every host; "
                         "Slurm and Open MPI are detected, otherwise give the three options below); process 0 "
                         "writes the files")
    mc.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="with --distributed: address of process 0's coordinator")
    mc.add_argument("--num-processes", type=int, default=None, help="with --distributed: number of processes")
    mc.add_argument("--process-id", type=int, default=None, help="with --distributed: this process's id")
    return mc


def use_cpu_devices(n: int | None) -> int | None:
    """Give JAX ``n`` CPU devices (default: :func:`usable_cores`) before it creates its backends, so that Monte Carlo
    shards its samples over every core. The Python equivalent, right after ``import jax``:
    ``jax.config.update("jax_num_cpu_devices", os.cpu_count())``.

    Leaves JAX alone when ``XLA_FLAGS`` already sets ``xla_force_host_platform_device_count`` (and ``n`` is None),
    or when JAX has computed already (the device count is fixed then). Returns the count set, or None."""
    import jax

    if n is None and "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    count = usable_cores() if n is None else n
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # backends exist already (the command called from Python after a computation)
        return None
    return count


def run(args) -> int:
    """Run the command (float64 already enabled by the caller). Bad input raises ``ScenarioError`` or the
    command's ``CommandError``, which ``formation_jax._cli.main`` prints as one line (exit status 2)."""
    import jax

    from .._campaigns.checkpoint import CheckpointMismatch, remove_checkpoint
    from .._campaigns.montecarlo import _monte_carlo, resolve_stepping, shared_stepping_refusal
    from .._scenario import ScenarioError, load_scenario
    from .errors import CommandError

    if args.cpu_devices is not None and args.cpu_devices < 1:
        raise CommandError(f"--cpu-devices must be >= 1, got {args.cpu_devices}")
    if not args.distributed and (args.coordinator is not None or args.num_processes is not None
                                 or args.process_id is not None):
        raise CommandError("--coordinator, --num-processes and --process-id need --distributed")
    use_cpu_devices(args.cpu_devices)  # every core of this host, with --distributed too (each process its host's)
    if args.distributed:  # before any computation
        jax.distributed.initialize(coordinator_address=args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)
    scenario = load_scenario(args.scenario)
    if scenario.montecarlo is None:
        raise ScenarioError(f"{args.scenario}: montecarlo: a [montecarlo] section is required "
                            "(samples, seed, [montecarlo.dispersion])")
    for flag, value, low in (("--samples", args.samples, 1), ("--chunk", args.chunk, 1),
                             ("--max-steps", args.max_steps, 1), ("--seed", args.seed, 0), ("--group", args.group, 1)):
        if value is not None and value < low:
            raise CommandError(f"{flag} must be >= {low}, got {value}")
    if args.seed is not None and args.seed >= 2**63:
        raise CommandError(f"--seed must be < 2**63, got {args.seed}")
    try:
        stepping = resolve_stepping(scenario, args.stepping)
    except ValueError as err:
        raise CommandError(f"--stepping {args.stepping}: {err}") from None
    if args.group is not None and stepping != "shared":
        raise CommandError("--group needs shared stepping" + (
            "" if args.stepping == "independent" else f" ({shared_stepping_refusal(scenario)})"))
    if args.no_checkpoint and (args.checkpoint is not None or args.restart):
        raise CommandError("--checkpoint and --restart need checkpoints (drop --no-checkpoint)")
    checkpoint = None
    if not args.no_checkpoint and jax.process_count() == 1:
        checkpoint = args.checkpoint if args.checkpoint is not None else os.path.abspath(args.out) + ".partial"
    out_dir = os.path.dirname(os.path.abspath(args.out))
    os.makedirs(out_dir, exist_ok=True)
    drawing = []  # (figures, their owners) sent to the figure processes, in the order they are reported
    solved = None
    if not args.no_plots and jax.process_index() == 0:  # the figure processes import matplotlib meanwhile
        from ..plots._draw import lower_priority
        from ..plots._process import start_for_command
        from ..plots.montecarlo import montecarlo_figures

        kinds = FIGURES["montecarlo"]  # in the order they are sent
        figure_process = start_for_command(args, usable_cores(), len(kinds))
        figure_process.prepare(kinds, scenario.followers.count)

        def solved(samples):  # the scatter needs no statistics: drawn while they are computed and the npz written
            scatter = montecarlo_figures(samples, args.plots, kinds=("scatter",))
            drawing.append((scatter, figure_process.submit(scatter)))
            # what is left here (statistics, files, summary) at the figure processes' priority: the figures being
            # drawn are what the command now waits for, and they had a tenth of a core beside it (a process of
            # its own only: main() called from Python leaves the caller's priority alone)
            if args.own_process:
                lower_priority()

    t0 = time.perf_counter()
    try:
        result = _monte_carlo(scenario, samples=args.samples, seed=args.seed, chunk=args.chunk,
                              progress=not args.no_progress, stepping=stepping, group=args.group, solver=None,
                              max_steps=args.max_steps, montecarlo=None, devices=None, checkpoint=checkpoint,
                              restart=args.restart, keep_checkpoint=True, solved=solved)
    except CheckpointMismatch as err:
        raise CommandError(str(err).replace("restart=True (the command: --restart)", "--restart")) from None
    elapsed = time.perf_counter() - t0
    if jax.process_index() != 0:  # every process holds the whole result; one writes it
        jax.distributed.shutdown()  # waits for process 0, whose coordination service the others' clients need
        return 0
    if solved is not None:  # drawn by the figure processes while the results are written
        envelopes = montecarlo_figures(result, args.plots, kinds=("envelopes",))
        drawing.insert(0, (envelopes, figure_process.submit(envelopes)))
    result.to_npz(args.out)  # atomic: a kill before this line leaves the checkpoint, after it the whole file
    if checkpoint is not None:
        remove_checkpoint(checkpoint)
    print(result.summary())
    print()
    print(f"{result.samples} samples in {elapsed:.1f} s on {jax.device_count()} device(s) (compilation included)")
    print(f"wrote results: {os.path.abspath(args.out)}")
    for sent, owner in drawing:
        for path in figure_process.collect(sent, owner):
            print(f"wrote figure: {os.path.abspath(path)}")
    if args.distributed:
        jax.distributed.shutdown()
    return 0
