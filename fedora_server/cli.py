"""The ``fedora`` console script.

  fedora run [CONFIG.yaml] [--set key=value ...] [--processes]   the main job
  fedora bench [--steps N] [--device cpu|cuda] [--threads N]     local-update steps/s
  fedora behaviours [TASK]                                       behaviour policies' own returns
  fedora trajectories RUN_DIR ... [--out PNG]                    TurtleBot paths of several runs' policies
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
from pathlib import Path

from common.config import ConfigError, ExperimentConfig, load_config
from common.data import DatasetError
from common.reporting import write_resolved_config
from common.runs import new_run_dir
from common.tasks import default_data_dir, ensure_client_datasets, reference_returns

FEDERATION_TIMEOUT_S = 6 * 3600


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fedora", description="FEDORA federated offline RL on Flower")
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="run an experiment (default: the embedded default federation)")
    run.add_argument("config", nargs="?", help="experiment YAML (see configs/); omitted = embedded default")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config field, e.g. --set rounds=5 (repeatable)")
    run.add_argument("--processes", action="store_true",
                     help="run a SuperLink and one SuperNode per client as separate processes on loopback")
    run.add_argument("--resume", metavar="RUN_DIR", type=Path,
                     help="continue an interrupted federated run from its last checkpoint, with its own config")
    run.add_argument("--timeout", type=float, default=FEDERATION_TIMEOUT_S, help="give up after this many seconds")

    bench = commands.add_parser("bench", help="local-update steps/s of the full FEDORA loss (Hopper-sized nets)")
    bench.add_argument("--steps", type=int, default=2000)
    bench.add_argument("--device", default="cpu")
    bench.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    bench.add_argument("--obs-dim", type=int, default=11)
    bench.add_argument("--action-dim", type=int, default=3)

    behaviours = commands.add_parser("behaviours", help="measure the behaviour policies' returns")
    behaviours.add_argument("task", nargs="?", default=ExperimentConfig().task)
    behaviours.add_argument("--episodes", type=int, default=100)

    trajectories = commands.add_parser(
        "trajectories", help="TurtleBot: one trajectory plot of the behaviours and several runs' final policies")
    trajectories.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR",
                              help="finished TurtleBot runs (FEDORA and baselines) to draw together")
    trajectories.add_argument("--out", type=Path, default=Path("trajectories-compared.png"))

    try:
        from common.data_cli import add_data_commands
    except ImportError:  # the MuJoCo data layer is optional at import time
        pass
    else:
        add_data_commands(commands)
    return parser


def run_command(args: argparse.Namespace) -> int:
    if args.resume is not None:
        run_dir = args.resume.resolve()
        config_file = run_dir / "config.yaml"
        config = load_config(config_file)
        if (run_dir / "summary.json").is_file():
            print(f"{run_dir} already finished all {config.rounds} rounds")
            print_summary(config, run_dir)
            return 0
    else:
        config = load_config(args.config, args.overrides)
        config = dataclasses.replace(config, data_dir=str(default_data_dir(config)))  # recorded as resolved
        run_dir = new_run_dir(config)
        config_file = write_resolved_config(run_dir, config)
    print(f"run directory: {run_dir}", flush=True)
    partition = ensure_client_datasets(config)
    reference_returns(config)
    if config.federated:
        from fedora_server.launch import run_federation

        status = run_federation(config, run_dir, config_file, partition, args.processes, args.timeout)
        if status != 0 or not (run_dir / "summary.json").is_file():
            print(f"fedora: the federation failed (flwr run exit status {status}); logs in {run_dir / 'logs'}",
                  file=sys.stderr)
            return status or 1
    else:
        from common.baselines import run_offline_baseline

        run_offline_baseline(config, run_dir, partition)
    print_summary(config, run_dir)
    return 0


def print_summary(config: ExperimentConfig, run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    print(f"\n{config.algorithm} on {config.task}: {summary['rounds']} rounds in {summary['wall_time_s']:.0f} s")
    policy = "federated policy" if config.federated else "policy"
    print(f"final {policy} over {summary['final_eval_episodes']} episodes: return "
          f"{summary['final_return']:.2f} ± {summary['final_return_std']:.2f}, normalized score "
          f"{summary['final_normalized_score']:.1f}")
    if config.task == "turtlebot":
        print(f"success rate {summary['final_success_rate']:.0%}, collision rate {summary['final_collision_rate']:.0%}")
    print(f"run directory: {run_dir}")


def bench_command(args: argparse.Namespace) -> int:
    from common.benchmark import benchmark_local_update

    result = benchmark_local_update(steps=args.steps, obs_dim=args.obs_dim, action_dim=args.action_dim,
                                    device=args.device, threads=args.threads)
    print(f"FEDORA local update, obs {args.obs_dim}, act {args.action_dim}, batch {result['batch_size']}, "
          f"{result['device']} ({result['threads']} threads): {result['steps_per_second']:.1f} steps/s "
          f"({result['steps']} steps in {result['seconds']:.2f} s)")
    return 0


def behaviours_command(args: argparse.Namespace) -> int:
    from common.evaluation import evaluate_behaviour
    from common.tasks import get_task

    task = get_task(args.task)
    for level in task.policy_levels:
        stats = evaluate_behaviour(task, level, args.episodes, seed=0)
        print(f"{task.name} {level:>14}: return {stats['mean_return']:9.2f} ± {stats['std_return']:7.2f}, "
              f"success {stats['success_rate']:.0%}, collision {stats['collision_rate']:.0%} "
              f"({args.episodes} episodes)")
    return 0


def trajectories_command(args: argparse.Namespace) -> int:
    from common.turtlebot_plot import plot_compared_runs

    labels = plot_compared_runs(args.run_dirs, args.out)
    print(f"{args.out}: behaviours and {', '.join(labels)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    # SIGTERM unwinds like Ctrl-C, so the launcher's cleanup stops every process it started.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    args = build_parser().parse_args(argv)
    handlers = {"run": run_command, "bench": bench_command, "behaviours": behaviours_command,
                "trajectories": trajectories_command}
    try:
        if args.command in handlers:
            return handlers[args.command](args)
        return args.handler(args)
    except (ConfigError, DatasetError) as error:
        print(f"fedora: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fedora: interrupted; every process this command started has been stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
