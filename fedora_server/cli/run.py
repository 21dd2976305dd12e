"""``fedora run``: one run (a federation or an offline baseline) into a new run directory, or resumed."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Any

from common.algorithm.device import DeviceError
from common.data.transitions import DatasetError
from common.runs.baselines import run_offline_baseline
from common.runs.config import (
    D3RLPY_ALGORITHMS,
    ConfigError,
    ExperimentConfig,
    data_dir,
    load_config,
    partition_dir,
    to_dict,
)
from common.runs.datasets import (
    behaviour_returns,
    check_partition,
    check_runnable,
    ensure_partition,
    reference_returns,
)
from common.runs.engine import run_batched_federation
from common.runs.offline import complete_spaces, run_task, server_view
from common.runs.rundir import (
    check_fits_memory,
    check_started_with,
    claim_run_dir,
    new_run_dir,
    read_summary,
    remove_failed_start,
)
from common.runs.server import resume_point
from common.tasks import TaskError
from fedora_server.console import RunConsole, dataset_progress
from fedora_server.launch import run_federation

FEDERATION_TIMEOUT_S = 6 * 3600
# Failures the CLI reports in one line (exit 2): bad input, not a bug.
EXPECTED_ERRORS = (ConfigError, DatasetError, TaskError, DeviceError)


def add_commands(commands: argparse._SubParsersAction) -> None:
    run = commands.add_parser("run", help="run an experiment (default: the embedded default federation)")
    run.add_argument(
        "config",
        nargs="?",
        help="experiment YAML, or a packaged config by name (pendulum, turtlebot, hopper-expert-medium); "
        "omitted = the embedded default",
    )
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. --set rounds=5 (repeatable)",
    )
    run.add_argument(
        "--processes",
        action="store_true",
        help="run a SuperLink and one SuperNode per client as separate processes on loopback",
    )
    run.add_argument(
        "--resume",
        metavar="RUN_DIR",
        type=Path,
        help="continue an interrupted federated run from its last checkpoint, with its own config",
    )
    run.add_argument("--timeout", type=float, default=FEDERATION_TIMEOUT_S, help="give up after this many seconds")
    run.add_argument(
        "--verbose",
        action="store_true",
        help="show Flower's and Ray's own logs too (always kept in RUN_DIR/logs/flower.log)",
    )
    run.set_defaults(handler=run_command)


def run_command(args: argparse.Namespace) -> int:
    if args.resume is not None:
        run_dir = args.resume.resolve()
        config_file = run_dir / "config.yaml"
        config = load_config(config_file)
        check_resume_matches(config, config_file, args)
        check_started_with(run_dir, config, config_file)
        check_runnable(config)
        summary = read_summary(run_dir)
        if summary is not None:
            print(f"{run_dir} already finished all {config.rounds} rounds")
            return print_summary(config, run_dir, summary)
        resume_point(run_dir)  # a damaged checkpoint or record is one line here, not a failed federation
        partition = prepare_run(config, args.processes)
    else:
        config = complete_spaces(resolved_data_dir(load_config(args.config, args.overrides)))
        partition = prepare_run(config, args.processes)  # before a run directory exists
        run_dir = new_run_dir(config)
    try:
        config_file = claim_run_dir(run_dir, server_view(config))  # task offline: no client path in it
        print(f"run directory: {run_dir}", flush=True)
        status = execute_run(
            config,
            run_dir,
            config_file,
            partition,
            RunConsole(config.rounds, run_dir / "logs" / "flower.log", args.verbose),
            args.processes,
            args.timeout,
        )
    except EXPECTED_ERRORS:
        if args.resume is None and remove_failed_start(run_dir):
            print(f"removed {run_dir}: the run did not start", flush=True)
        raise
    return status if status else print_summary(config, run_dir, read_summary(run_dir))


def prepare_run(config: ExperimentConfig, processes: bool = False) -> Path:
    """Everything a run needs that can fail before its run directory exists: the task, the device, the memory,
    the partition (built on first use) and the reference returns. Returns the partition."""
    if processes and config.engine == "batched":
        raise ConfigError("--processes runs a Flower federation; it does not go with engine=batched")
    check_runnable(config)
    check_fits_memory(config)
    try:
        partition = ensure_partition(config, progress=dataset_progress())
    except OSError as error:
        field = "partition_dir" if config.partition_dir else "data_dir"
        raise ConfigError(
            f"{error.filename or partition_dir(config)}: field '{field}' = {getattr(config, field)!r} "
            f"cannot hold the run's datasets ({error.strerror or error})"
        ) from None
    check_partition(config, partition)
    reference_returns(config)  # measured (or read) here, before a server process needs them
    behaviour_returns(config)
    return partition


def execute_run(
    config: ExperimentConfig,
    run_dir: Path,
    config_file: Path,
    partition: Path,
    console: RunConsole,
    processes: bool,
    timeout: float,
) -> int:
    """Run ``config`` into ``run_dir`` on its engine (a federated run resumes from a checkpoint there);
    0 once the run's summary is written."""
    try:
        if config.algorithm in D3RLPY_ALGORITHMS:
            run_d3rlpy(config, run_dir, partition, console)
        elif not config.federated:
            run_offline_baseline(config, run_dir, partition, progress=console.line)
        elif config.engine == "batched":
            run_batched_federation(config, run_dir, partition, progress=console.line)
        else:
            status = run_federation_patiently(config, run_dir, config_file, partition, processes, timeout, console)
            if not (run_dir / "summary.json").is_file():
                print(
                    f"fedora: the federation failed (flwr run exit status {status}); logs in {run_dir / 'logs'}",
                    file=sys.stderr,
                )
                return status or 1
    finally:
        console.close()
    return 0


# Ray gives a new local instance's raylet a fixed 30 s to register (ray/_private/node.py); on a small machine
# whose cores are busy it can take longer, and Flower's simulation then fails before round 1.
RAY_START_TIMEOUT = "The current node timed out during startup"
RAY_START_ATTEMPTS = 3


def run_federation_patiently(
    config: ExperimentConfig,
    run_dir: Path,
    config_file: Path,
    partition: Path,
    processes: bool,
    timeout: float,
    console: RunConsole,
) -> int:
    """:func:`run_federation`, started again (from the run's checkpoint) when Ray's local start timed out."""
    for attempt in range(1, RAY_START_ATTEMPTS + 1):
        ray_timed_out = False

        def line(text: str) -> None:
            nonlocal ray_timed_out
            ray_timed_out = ray_timed_out or RAY_START_TIMEOUT in text
            console.line(text)

        status = run_federation(config, run_dir, config_file, partition, processes, timeout, line)
        if (run_dir / "summary.json").is_file() or not ray_timed_out or attempt == RAY_START_ATTEMPTS:
            return status
        print(
            f"fedora: Ray's local start timed out (its raylet gets 30 s; the cores are busy); starting the "
            f"federation again from its last checkpoint (attempt {attempt + 1} of {RAY_START_ATTEMPTS})",
            file=sys.stderr,
        )
    return status


def run_d3rlpy(config: ExperimentConfig, run_dir: Path, partition: Path, console: RunConsole) -> None:
    try:  # an optional library, installed apart (it pins an older gymnasium)
        from fedora_tools.d3rlpy_baselines import run_d3rlpy_baseline
    except ModuleNotFoundError as error:
        raise ConfigError(
            f"field 'algorithm' = {config.algorithm!r} needs d3rlpy ({error}): run `make d3rlpy`, or "
            "pip install --no-deps -r fedora_tools/d3rlpy-requirements.txt"
        ) from None
    run_d3rlpy_baseline(config, run_dir, partition, progress=console.line)


def resolved_data_dir(config: ExperimentConfig) -> ExperimentConfig:
    return dataclasses.replace(config, data_dir=str(data_dir(config)))  # recorded as resolved


def check_resume_matches(config: ExperimentConfig, config_file: Path, args: argparse.Namespace) -> None:
    """A resumed run continues with its own config; a CONFIG or --set given with --resume must say the same."""
    if args.config is None and not args.overrides:
        return
    given = resolved_data_dir(load_config(args.config or config_file, args.overrides))
    differing = [key for key, value in to_dict(given).items() if to_dict(config)[key] != value]
    if differing:
        raise ConfigError(
            f"{config_file}: --resume continues with the run's own config, which differs from the one "
            f"given in field(s) {', '.join(differing)}; drop CONFIG and --set, or start a new run"
        )


def print_summary(config: ExperimentConfig, run_dir: Path, summary: dict[str, Any] | None) -> int:
    """Print the run's summary; 1 when the run failed."""
    if summary is None:
        print(f"fedora: the run ended without a summary; its logs are in {run_dir / 'logs'}", file=sys.stderr)
        return 1
    if summary.get("status") == "failed":
        print(f"fedora: the run failed after {summary['rounds']} rounds: {summary['reason']}", file=sys.stderr)
        print(f"run directory: {run_dir}")
        return 1
    print(f"\n{config.algorithm} on {config.task}: {summary['rounds']} rounds in {summary['wall_time_s']:.0f} s")
    if summary.get("evaluated_online") is False:
        print(f"{summary['evaluation']}; exported policy: {run_dir / 'policy.npz'}\nrun directory: {run_dir}")
        return 0
    policy = "federated policy" if config.federated else "policy"
    score = summary["final_normalized_score"]
    print(
        f"final {policy} over {summary['final_eval_episodes']} episodes: return "
        f"{summary['final_return']:.2f} ± {summary['final_return_std']:.2f}, "
        + ("no normalized score (no reference returns)" if math.isnan(score) else f"normalized score {score:.1f}")
    )
    if run_task(config).reports_success:
        print(f"success rate {summary['final_success_rate']:.0%}, collision rate {summary['final_collision_rate']:.0%}")
    if summary.get("clients_never_used"):
        print(f"clients that never took part: {', '.join(summary['clients_never_used'])}")
    print(f"run directory: {run_dir}")
    return 0
