"""``fedora experiment`` (a grid of runs, then its report) and ``fedora report`` (a report of finished runs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from common.runs.config import ConfigError, ExperimentConfig
from common.runs.engine import BatchedRun, run_batched_federations
from common.runs.experiment import (
    CONFIRM_RUNS,
    PlannedRun,
    load_experiment,
    packaged_experiment,
    plan_runs,
    planned_count,
    planned_pairs,
    run_experiment,
    run_state,
)
from common.runs.results import find_runs, results_table, update_readme, write_report
from common.runs.rundir import claim_run_dir, remove_failed_start
from fedora_server.cli.arguments import positive_int, seed_list
from fedora_server.cli.run import (
    EXPECTED_ERRORS,
    FEDERATION_TIMEOUT_S,
    execute_run,
    prepare_run,
    resolved_data_dir,
)
from fedora_server.console import RunConsole


def add_commands(commands: argparse._SubParsersAction) -> None:
    experiment = commands.add_parser(
        "experiment", help="run a grid of configs x seeds (resumable), then write results.json and report.md"
    )
    experiment.add_argument(
        "file", help="experiment YAML, or a packaged one by name (fig5-turtlebot, fig1-hopper, ...)"
    )
    experiment.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field in every cell, e.g. --set rounds=5 (repeatable)",
    )
    experiment.add_argument(
        "--seeds", type=seed_list, default=None, help="seeds to run, e.g. 0,1,2,3 (default: the file's)"
    )
    experiment.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="CELL",
        help="run only this cell, by its name as --list prints it (repeatable)",
    )
    experiment.add_argument("--out", type=Path, default=None, help="output directory (default: runs/experiments/NAME)")
    experiment.add_argument("--list", action="store_true", help="print the planned runs and their state, run nothing")
    experiment.add_argument(
        "--processes",
        action="store_true",
        help="with engine flower: each run as separate SuperLink/SuperNode processes",
    )
    experiment.add_argument(
        "--together",
        type=positive_int,
        default=1,
        metavar="N",
        help="train up to N runs of the batched engine that share a model and an objective (the seeds of a "
        "cell, say) as one computation; each keeps its own run directory (default 1: one after another)",
    )
    experiment.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run each run (or group of --together runs) as a task on the Ray cluster at ADDRESS "
        "(host:port of its head, or auto); --out must be a directory every node sees at the same path",
    )
    experiment.add_argument(
        "--yes",
        action="store_true",
        help=f"run a grid of more than {CONFIRM_RUNS} runs (without it such a grid is refused)",
    )
    experiment.set_defaults(handler=experiment_command)

    report = commands.add_parser("report", help="results.json, report.md and figures from finished runs")
    report.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="run directories, or directories holding runs (an experiment's output)",
    )
    report.add_argument(
        "--out",
        type=Path,
        default=None,
        help="where to write the report (default: the single DIR given, else ./report)",
    )
    report.add_argument("--title", default=None, help="the report's title (default: the directory's name)")
    report.add_argument(
        "--readme",
        type=Path,
        default=None,
        metavar="README.md",
        help="afterwards rewrite that file's '<!-- fedora report: DIR -->' blocks from DIR/results.json",
    )
    report.set_defaults(handler=report_command)


def experiment_command(args: argparse.Namespace) -> int:
    experiment = load_experiment(args.file)
    out = (args.out or Path("runs") / "experiments" / experiment.name).resolve()
    count = planned_count(experiment, args.seeds, args.only)
    if count > CONFIRM_RUNS and not (args.yes or args.list):
        raise ConfigError(
            f"{experiment.source}: the grid plans {count} runs, more than {CONFIRM_RUNS}; add --yes to "
            "run them all, or narrow it with --only or --seeds (--list shows them)"
        )
    runs = plan_runs(experiment, out, args.overrides, args.seeds, args.only)
    command = " ".join(
        [
            "fedora experiment",
            str(args.file),
            *[f"--set {o}" for o in args.overrides],
            *([f"--seeds {','.join(map(str, args.seeds))}"] if args.seeds else []),
            *[f"--only '{cell}'" for cell in args.only],
            *([f"--out {args.out}"] if args.out else []),
            *([f"--together {args.together}"] if args.together > 1 else []),
            *([f"--ray {args.ray}"] if args.ray else []),
        ]
    )
    if args.list:
        for run in runs:
            print(f"{run_state(run):>8}  {run.cell}, seed {run.seed}: {run.run_dir}")
        return 0

    def report() -> None:
        write_report(
            [out / "runs"],
            out,
            experiment.name,
            command,
            experiment.note,
            order=list(dict.fromkeys(run.cell for run in runs)),
            planned=planned_pairs(experiment, args.seeds),
        )

    if args.ray is not None:
        if args.processes:
            raise ConfigError("--ray and --processes: a grid on Ray trains on the batched engine, without Flower")
        from fedora_server.cluster import run_experiment_on_ray  # Ray takes seconds to import

        counts = run_experiment_on_ray(args.ray, runs, args.together, report)
    else:
        counts = run_experiment(
            runs,
            lambda config, run_dir, label: execute(config, run_dir, label, args.processes),
            report,
            together=args.together,
            execute_together=lambda group, labels: execute_together(group, labels, args.processes),
        )
    if not (out / "results.json").is_file():
        report()  # every run was already done
    print(
        f"{experiment.name}: {counts['finished']} runs finished, {counts['failed']} failed, "
        f"{counts['skipped']} already done; report: {out / 'report.md'}"
    )
    return 1 if counts["failed"] else 0


def execute(config: ExperimentConfig, run_dir: Path, label: str, processes: bool = False) -> None:
    """One run of a grid, started or resumed in ``run_dir`` (the CLI's own run path)."""
    config = resolved_data_dir(config)
    partition = prepare_run(config, processes)  # before its run directory exists
    new = not run_dir.exists()
    try:
        config_file = claim_run_dir(run_dir, config)
        console = RunConsole(config.rounds, run_dir / "logs" / "flower.log", prefix=f"{label} | ")
        status = execute_run(config, run_dir, config_file, partition, console, processes, FEDERATION_TIMEOUT_S)
    except EXPECTED_ERRORS:
        if new:
            remove_failed_start(run_dir)
        raise
    if status:
        raise ConfigError(f"{run_dir}: the run failed; its logs are in {run_dir / 'logs'}")


def execute_together(group: list[PlannedRun], labels: list[str], processes: bool = False) -> None:
    """The group's runs as one batched computation, each started (or resumed) in its own directory."""
    members, consoles, made = [], [], []
    try:
        for run, label in zip(group, labels):
            config = resolved_data_dir(run.config)
            partition = prepare_run(config, processes)
            if not run.run_dir.exists():
                made.append(run.run_dir)
            claim_run_dir(run.run_dir, config)
            console = RunConsole(config.rounds, run.run_dir / "logs" / "flower.log", prefix=f"{label} | ")
            consoles.append(console)
            members.append(BatchedRun(config, run.run_dir, partition, console.line))
        run_batched_federations(members)
    except EXPECTED_ERRORS:
        for run_dir in made:
            remove_failed_start(run_dir)
        raise
    finally:
        for console in consoles:
            console.close()


def report_command(args: argparse.Namespace) -> int:
    out = args.out or (args.paths[0] if len(args.paths) == 1 else Path("report"))
    command = "fedora report " + " ".join(map(str, args.paths)) + (f" --out {args.out}" if args.out else "")
    names = [run.config.get("name", "") for run in find_runs(args.paths, warn=lambda line: None)]
    experiment = packaged_experiment(names)
    planned = planned_pairs(experiment) if experiment else []
    results = write_report(
        args.paths,
        out,
        args.title or out.resolve().name,
        command,
        experiment.note if experiment else "",
        order=list(dict.fromkeys(cell for cell, _ in planned)),  # the file's order, as `fedora experiment` writes it
        planned=planned,
    )
    print(results_table(results["cells"]))
    print(f"\nreport: {out / 'report.md'}")
    if args.readme is not None:
        for directory in update_readme(args.readme, args.readme.resolve().parent):
            print(f"{args.readme}: table of {directory} rewritten")
    return 0
