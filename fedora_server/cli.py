"""The ``fedora`` console script: the project's one command-line front end.

  fedora run [CONFIG] [--set key=value ...] [--processes]        the main job
  fedora experiment EXPERIMENT.yaml [--seeds 0,1] [--only CELL]  a grid of runs, then its report
  fedora report RUN_OR_EXPERIMENT_DIR ... [--out DIR]            tables and figures from finished runs
  fedora bench [--clients N] [--engine E] [--precision P] [--json]  local-update steps/s
  fedora behaviours [TASK]                                       behaviour policies' own returns
  fedora trajectories RUN_DIR ... [--out PNG]                    paths of several runs' final policies
  fedora data train-behaviour|export-behaviour|build|inspect     MuJoCo behaviour policies and datasets
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import sys
import time
import traceback
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from common.algorithm.batched import PRECISIONS
from common.algorithm.device import BF16_EMULATED, DeviceError
from common.data.formats import datasets_root
from common.data.inspect import inspect_source, level_from_name
from common.data.transitions import DatasetError
from common.runs.baselines import run_offline_baseline
from common.runs.benchmark import ENGINES, benchmark_local_update
from common.runs.compare import plot_compared_runs
from common.runs.config import (
    ConfigError,
    ExperimentConfig,
    data_dir,
    load_config,
    to_dict,
)
from common.runs.datasets import (
    check_partition,
    check_runnable,
    ensure_partition,
    reference_returns,
)
from common.runs.engine import run_batched_federation
from common.runs.experiment import load_experiment, plan_runs, run_experiment, run_state
from common.runs.recorder import write_resolved_config
from common.runs.results import results_table, update_readme, write_report
from common.runs.rundir import new_run_dir
from common.tasks import TaskError, get_task
from common.tasks.base import evaluate_behaviour, normalized_score
from common.tasks.citylearn import CityLearnTask
from common.tasks.citylearn import load_manifest as load_citylearn_manifest
from common.tasks.citylearn import load_payload as load_citylearn_payload
from common.tasks.mujoco import MujocoTask
from common.tasks.mujoco import levels as mujoco_levels
from common.tasks.mujoco.policies import (
    BEHAVIOURS_DIR,
    ENV_FAMILIES,
    LEVELS,
    committed_levels,
    load_behaviour_policy,
)
from fedora_server.console import RunConsole, dataset_progress
from fedora_server.launch import run_federation

FEDERATION_TIMEOUT_S = 6 * 3600


def package_version() -> str:
    try:
        return version("fedora-flower")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not >= 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fedora", description="FEDORA federated offline RL on Flower")
    parser.add_argument("--version", action="version", version=f"fedora {package_version()}")
    parser.add_argument("--debug", action="store_true", help="print the traceback of an expected failure too")
    commands = parser.add_subparsers(dest="command", required=True)

    run = commands.add_parser("run", help="run an experiment (default: the embedded default federation)")
    run.add_argument("config", nargs="?",
                     help="experiment YAML, or a packaged config by name (pendulum, turtlebot, hopper-expert-medium); "
                          "omitted = the embedded default")
    run.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override a config field, e.g. --set rounds=5 (repeatable)")
    run.add_argument("--processes", action="store_true",
                     help="run a SuperLink and one SuperNode per client as separate processes on loopback")
    run.add_argument("--resume", metavar="RUN_DIR", type=Path,
                     help="continue an interrupted federated run from its last checkpoint, with its own config")
    run.add_argument("--timeout", type=float, default=FEDERATION_TIMEOUT_S, help="give up after this many seconds")
    run.add_argument("--verbose", action="store_true",
                     help="show Flower's and Ray's own logs too (always kept in RUN_DIR/logs/flower.log)")

    experiment = commands.add_parser(
        "experiment", help="run a grid of configs x seeds (resumable), then write results.json and report.md")
    experiment.add_argument("file", help="experiment YAML, or a packaged one by name (fig5-turtlebot, fig1-hopper, ...)")
    experiment.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                            help="override a config field in every cell, e.g. --set rounds=5 (repeatable)")
    experiment.add_argument("--seeds", type=seed_list, default=None, help="seeds to run, e.g. 0,1,2,3 (default: the file's)")
    experiment.add_argument("--only", action="append", default=[], metavar="CELL",
                            help="run only this cell, by its name as --list prints it (repeatable)")
    experiment.add_argument("--out", type=Path, default=None, help="output directory (default: runs/experiments/NAME)")
    experiment.add_argument("--list", action="store_true", help="print the planned runs and their state, run nothing")
    experiment.add_argument("--processes", action="store_true",
                            help="with engine flower: each run as separate SuperLink/SuperNode processes")

    report = commands.add_parser("report", help="results.json, report.md and figures from finished runs")
    report.add_argument("paths", nargs="+", type=Path, metavar="DIR",
                        help="run directories, or directories holding runs (an experiment's output)")
    report.add_argument("--out", type=Path, default=None,
                        help="where to write the report (default: the single DIR given, else ./report)")
    report.add_argument("--title", default=None, help="the report's title (default: the directory's name)")
    report.add_argument("--readme", type=Path, default=None, metavar="README.md",
                        help="afterwards rewrite that file's '<!-- fedora report: DIR -->' blocks from DIR/results.json")

    bench = commands.add_parser(
        "bench", help="local-update steps/s of the full FEDORA loss (Hopper-sized nets, batch 256, |D_i| 5000)")
    bench.add_argument("--steps", type=positive_int, default=2000, help="local steps timed, per client")
    bench.add_argument("--warmup", type=positive_int, default=200, help="untimed local steps first, per client")
    bench.add_argument("--clients", type=positive_int, default=1, help="clients updated in one round")
    bench.add_argument("--engine", choices=ENGINES, default="single",
                       help="single: one learner per client, in turn; batched: all clients as one computation")
    bench.add_argument("--precision", choices=PRECISIONS, default="fp32",
                       help="bf16: matmuls under autocast (batched engine only); state and losses stay fp32")
    bench.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    bench.add_argument("--threads", type=positive_int, default=None, help="torch CPU threads (default: torch's choice)")
    bench.add_argument("--obs-dim", type=positive_int, default=11, help="observation width (Hopper: 11)")
    bench.add_argument("--action-dim", type=positive_int, default=3, help="action width (Hopper: 3)")
    bench.add_argument("--json", action="store_true", help="end with one JSON line of the measurement")

    behaviours = commands.add_parser("behaviours", help="measure the behaviour policies' returns")
    behaviours.add_argument("task", nargs="?", default=ExperimentConfig().task,
                            help="turtlebot (default), pendulum, hopper, halfcheetah or walker2d")
    behaviours.add_argument("--episodes", type=positive_int, default=100,
                            help="episodes per behaviour (scripted tasks; a MuJoCo task prints the returns its "
                            "committed manifests record)")

    trajectories = commands.add_parser(
        "trajectories", help="TurtleBot: one trajectory plot of the behaviours and several runs' final policies")
    trajectories.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR",
                              help="finished TurtleBot runs (FEDORA and baselines) to draw together")
    trajectories.add_argument("--out", type=Path, default=Path("trajectories-compared.png"), help="the PNG to write")

    data = commands.add_parser("data", help="offline MuJoCo datasets: behaviour policies, builds, inspection")
    add_data_commands(data.add_subparsers(dest="data_command", required=True))
    return parser


def seed_list(text: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of whole numbers") from None


def run_command(args: argparse.Namespace) -> int:
    if args.resume is not None:
        run_dir = args.resume.resolve()
        config_file = run_dir / "config.yaml"
        config = load_config(config_file)
        check_resume_matches(config, config_file, args)
        check_runnable(config)
        if (run_dir / "summary.json").is_file():
            print(f"{run_dir} already finished all {config.rounds} rounds")
            return print_summary(config, run_dir)
    else:
        config = resolved_data_dir(load_config(args.config, args.overrides))
        check_runnable(config)  # before a run directory exists
        run_dir = new_run_dir(config)
        config_file = write_resolved_config(run_dir, config)
    print(f"run directory: {run_dir}", flush=True)
    status = execute_run(config, run_dir, config_file, RunConsole(config.rounds, run_dir / "logs" / "flower.log",
                                                                  args.verbose), args.processes, args.timeout)
    return status if status else print_summary(config, run_dir)


def execute_run(config: ExperimentConfig, run_dir: Path, config_file: Path, console: RunConsole, processes: bool,
                timeout: float) -> int:
    """Run ``config`` into ``run_dir`` on its engine (a federated run resumes from a checkpoint there);
    0 once the run's summary is written."""
    partition = ensure_partition(config, progress=dataset_progress())
    check_partition(config, partition)
    reference_returns(config)
    try:
        if config.algorithm in ("cql", "iql"):
            run_d3rlpy(config, run_dir, partition, console)
        elif not config.federated:
            run_offline_baseline(config, run_dir, partition, progress=console.line)
        elif config.engine == "batched":
            if processes:
                raise ConfigError("--processes runs a Flower federation; it does not go with engine=batched")
            run_batched_federation(config, run_dir, partition, progress=console.line)
        else:
            status = run_federation(config, run_dir, config_file, partition, processes, timeout, console.line)
            if not (run_dir / "summary.json").is_file():
                print(f"fedora: the federation failed (flwr run exit status {status}); logs in {run_dir / 'logs'}",
                      file=sys.stderr)
                return status or 1
    finally:
        console.close()
    return 0


def run_d3rlpy(config: ExperimentConfig, run_dir: Path, partition: Path, console: RunConsole) -> None:
    try:  # an optional library, installed apart (it pins an older gymnasium)
        from fedora_tools.d3rlpy_baselines import run_d3rlpy_baseline
    except ModuleNotFoundError as error:
        raise ConfigError(f"field 'algorithm' = {config.algorithm!r} needs d3rlpy ({error}): run `make d3rlpy`, or "
                          "pip install --no-deps -r fedora_tools/d3rlpy-requirements.txt") from None
    run_d3rlpy_baseline(config, run_dir, partition, progress=console.line)


def experiment_command(args: argparse.Namespace) -> int:
    experiment = load_experiment(args.file)
    out = (args.out or Path("runs") / "experiments" / experiment.name).resolve()
    runs = plan_runs(experiment, out, args.overrides, args.seeds, args.only)
    command = " ".join(["fedora experiment", str(args.file), *[f"--set {o}" for o in args.overrides],
                        *([f"--seeds {','.join(map(str, args.seeds))}"] if args.seeds else []),
                        *[f"--only '{cell}'" for cell in args.only], *([f"--out {args.out}"] if args.out else [])])
    if args.list:
        for run in runs:
            print(f"{run_state(run):>8}  {run.cell}, seed {run.seed}: {run.run_dir}")
        return 0

    def execute(config: ExperimentConfig, run_dir: Path, label: str) -> None:
        config = resolved_data_dir(config)
        run_dir.mkdir(parents=True, exist_ok=True)
        config_file = write_resolved_config(run_dir, config)
        console = RunConsole(config.rounds, run_dir / "logs" / "flower.log", prefix=f"{label} | ")
        if execute_run(config, run_dir, config_file, console, args.processes, FEDERATION_TIMEOUT_S):
            raise ConfigError(f"{run_dir}: the run failed; its logs are in {run_dir / 'logs'}")

    def report() -> None:
        write_report([out / "runs"], out, experiment.name, command, experiment.note,
                     order=list(dict.fromkeys(run.cell for run in runs)))

    counts = run_experiment(runs, execute, report)
    if not (out / "results.json").is_file():
        report()  # every run was already done
    print(f"{experiment.name}: {counts['finished']} runs finished, {counts['failed']} failed, "
          f"{counts['skipped']} already done; report: {out / 'report.md'}")
    return 1 if counts["failed"] else 0


def report_command(args: argparse.Namespace) -> int:
    out = args.out or (args.paths[0] if len(args.paths) == 1 else Path("report"))
    command = "fedora report " + " ".join(map(str, args.paths)) + (f" --out {args.out}" if args.out else "")
    results = write_report(args.paths, out, args.title or out.resolve().name, command)
    print(results_table(results["cells"]))
    print(f"\nreport: {out / 'report.md'}")
    if args.readme is not None:
        for directory in update_readme(args.readme, args.readme.resolve().parent):
            print(f"{args.readme}: table of {directory} rewritten")
    return 0


def resolved_data_dir(config: ExperimentConfig) -> ExperimentConfig:
    return dataclasses.replace(config, data_dir=str(data_dir(config)))  # recorded as resolved


def check_resume_matches(config: ExperimentConfig, config_file: Path, args: argparse.Namespace) -> None:
    """A resumed run continues with its own config; a CONFIG or --set given with --resume must say the same."""
    if args.config is None and not args.overrides:
        return
    given = resolved_data_dir(load_config(args.config or config_file, args.overrides))
    differing = [key for key, value in to_dict(given).items() if to_dict(config)[key] != value]
    if differing:
        raise ConfigError(f"{config_file}: --resume continues with the run's own config, which differs from the one "
                          f"given in field(s) {', '.join(differing)}; drop CONFIG and --set, or start a new run")


def print_summary(config: ExperimentConfig, run_dir: Path) -> int:
    """Print the run's summary; 1 when the run failed."""
    summary = json.loads((run_dir / "summary.json").read_text())
    if summary.get("status") == "failed":
        print(f"fedora: the run failed after {summary['rounds']} rounds: {summary['reason']}", file=sys.stderr)
        print(f"run directory: {run_dir}")
        return 1
    print(f"\n{config.algorithm} on {config.task}: {summary['rounds']} rounds in {summary['wall_time_s']:.0f} s")
    policy = "federated policy" if config.federated else "policy"
    print(f"final {policy} over {summary['final_eval_episodes']} episodes: return "
          f"{summary['final_return']:.2f} ± {summary['final_return_std']:.2f}, normalized score "
          f"{summary['final_normalized_score']:.1f}")
    if get_task(config.task).reports_success:
        print(f"success rate {summary['final_success_rate']:.0%}, collision rate {summary['final_collision_rate']:.0%}")
    if summary.get("clients_never_used"):
        print(f"clients that never took part: {', '.join(summary['clients_never_used'])}")
    print(f"run directory: {run_dir}")
    return 0


def bench_command(args: argparse.Namespace) -> int:
    try:
        result = benchmark_local_update(steps=args.steps, clients=args.clients, engine=args.engine,
                                        precision=args.precision, obs_dim=args.obs_dim, action_dim=args.action_dim,
                                        device=args.device, threads=args.threads, warmup=args.warmup)
    except (ValueError, RuntimeError) as error:  # an unknown device, a missing CUDA, bf16 on the single engine
        raise ConfigError(f"bench: {error}") from None
    print(f"FEDORA local update, {result['clients']} client(s), {result['engine']} engine, {result['precision']}, "
          f"obs {args.obs_dim}, act {args.action_dim}, batch {result['batch_size']}, {result['device']} "
          f"({result['threads']} threads): {result['client_steps_per_s']:.1f} client steps/s "
          f"({result['steps']} steps per client in {result['seconds']:.2f} s) on {result['processor']}")
    if result["precision"] == "bf16" and not result["native_bf16"]:
        print(BF16_EMULATED)
    if args.json:
        print(json.dumps(result))
    return 0


def behaviours_command(args: argparse.Namespace) -> int:
    task = get_task(args.task)
    if isinstance(task, MujocoTask):  # committed policies: their manifests' measured returns, not a new rollout
        print_committed_behaviours(task)
        return 0
    if isinstance(task, CityLearnTask):
        print_citylearn_behaviours(task)
        return 0
    for level in task.policy_levels:
        stats = evaluate_behaviour(task, level, args.episodes, seed=0)
        print(f"{task.name} {level:>14}: return {stats.mean_return:9.2f} ± {stats.std_return:7.2f}, "
              f"success {stats.success_rate:.0%}, collision {stats.collision_rate:.0%} "
              f"({args.episodes} episodes)")
    return 0


def print_committed_behaviours(task: MujocoTask) -> None:
    levels = committed_levels(task.env_id)
    for manifest in levels:
        level, normalized = manifest["level"], manifest["normalized"]
        if level in task.policy_levels:
            load_behaviour_policy(task.env_id, level)  # the policy itself is there and readable, not just its manifest
        v5 = "no v5 expert yet" if normalized["v5"] is None else f"{normalized['v5']:6.1f} v5"
        steps = f", step {manifest['env_steps']}" if manifest.get("env_steps") else ""
        spread = f" ± {manifest['return_std']:7.1f}" if "return_std" in manifest else ""
        episodes = manifest.get("eval_episodes") or manifest.get("episodes")
        print(f"{task.name} {level:>14}: return {manifest['return_mean']:8.1f}{spread} "
              f"({episodes} episodes, {manifest.get('algorithm', '?')}{steps}); normalized "
              f"{normalized['d4rl']:6.1f} D4RL, {v5}")
    missing = [level for level in LEVELS if level not in {m["level"] for m in levels}]
    if missing:
        print(f"{task.name}: not committed yet: {', '.join(missing)}")


def print_citylearn_behaviours(task: CityLearnTask) -> None:
    references = task.reference_returns(Path())
    for level in task.levels:
        manifest = load_citylearn_manifest(level)
        if level != task.random_level:
            load_citylearn_payload(level)  # the policy itself is there and readable, not just its manifest
        steps = f", SAC step {manifest['env_steps']}" if "env_steps" in manifest else ""
        print(f"{task.name} {level:>7}: {manifest['return_mean']:8.1f} ± {manifest['return_std']:6.1f} kWh saved a "
              f"week ({manifest['weeks']} weeks{steps}); normalized {normalized_score(manifest['return_mean'], references):6.1f}")


def trajectories_command(args: argparse.Namespace) -> int:
    labels = plot_compared_runs(args.run_dirs, args.out)
    print(f"{args.out}: behaviours and {', '.join(labels)}")
    return 0


def add_data_commands(subparsers) -> None:
    """``fedora data train-behaviour|export-behaviour|build|inspect``; each carries ``args.handler``."""
    supported_envs = tuple(ENV_FAMILIES)

    train = subparsers.add_parser("train-behaviour", help="train (or resume) a TQC behaviour policy online; "
                                  "citylearn: train SAC and export its levels")
    train.add_argument("env_id", choices=(*supported_envs, "citylearn"), help="the MuJoCo environment, or citylearn")
    train.add_argument("--seed", type=int, default=0, help="training seed (also names the run directories)")
    train.add_argument("--total-steps", type=positive_int, default=None,
                       help="environment steps in all (default: 1000000; citylearn: 40500)")
    train.add_argument("--run-dir", type=Path, default=None,
                       help="committed state (default: behaviour-training/<env> in the checkout)")
    train.add_argument("--local-dir", type=Path, default=None,
                       help=f"the replay buffer (default: {mujoco_levels.BEHAVIOUR_RUNS_DIR}/<env>__tqc__<seed>)")
    train.add_argument("--eval-every", type=positive_int, default=10_000, help="steps between evaluations")
    train.add_argument("--checkpoint-every", type=positive_int, default=10_000,
                       help="steps between resumable checkpoints (learner state and replay buffer)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--status", action="store_true", help="print the run's evaluations and exit")
    train.set_defaults(handler=handle_train_behaviour)

    export = subparsers.add_parser("export-behaviour",
                                   help="copy a run's expert/medium actors and medium-replay snapshots into behaviours/")
    export.add_argument("env_id", choices=(*supported_envs, "citylearn"), help="the MuJoCo environment, or citylearn")
    export.add_argument("--seed", type=int, default=0, help="the training run's seed")
    export.add_argument("--run-dir", type=Path, default=None, help="the training run (default: as train-behaviour)")
    export.add_argument("--out", type=Path, default=None, help=f"default: {BEHAVIOURS_DIR}")
    export.add_argument("--episodes", type=positive_int, default=20, help="fresh episodes measuring each level")
    export.set_defaults(handler=handle_export_behaviour)

    _add_build_commands(subparsers)


def _run_dirs(args) -> tuple[Path, Path]:
    """(committed, local) directories of the training run ``args`` names."""
    from fedora_tools.behaviour_training import run_dirs  # reproduction tooling

    committed, local = run_dirs(args.env_id, args.seed)
    return args.run_dir or committed, getattr(args, "local_dir", None) or local


def handle_train_behaviour(args) -> int:
    # reproduction tooling, and its sbx / JAX extra, only when asked for
    from fedora_tools.behaviour_training import (
        BehaviourTrainingConfig,
        read_evaluations,
        read_state,
        train_behaviour,
    )

    if args.env_id == "citylearn":
        return train_citylearn_behaviours(args)
    run_dir, local_dir = _run_dirs(args)
    if args.status:
        state, evaluations = read_state(run_dir), read_evaluations(run_dir)
        if state is None and not evaluations:
            print(f"{run_dir}: no run yet")
            return 1
        if state is None:
            print(f"{run_dir}: no checkpoint yet (the first is at step {args.checkpoint_every})")
        else:
            print(f"{run_dir}: checkpoint at step {state['checkpoint_step']}, "
                  f"fine snapshots until step {state['fine_snapshots_until']}")
        for record in evaluations:
            print(f"  step {record['step']:>8}  return {record['return_mean']:9.1f} ± {record['return_std']:.1f}")
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    config = BehaviourTrainingConfig(
        env_id=args.env_id,
        seed=args.seed,
        total_steps=args.total_steps or 1_000_000,
        eval_every=args.eval_every,
        checkpoint_every=args.checkpoint_every,
    )
    train_behaviour(config, run_dir, local_dir, progress=not args.no_progress)
    print(f"{run_dir}: done")
    return 0


def train_citylearn_behaviours(args) -> int:
    """SAC on CityLearn from scratch (train-behaviour), then its expert / high / low checkpoints into the
    task's behaviours/ (both commands)."""
    from fedora_tools.citylearn_behaviours import CityLearnSACConfig, export_levels, run_dir_for, train_sac

    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    run_dir = args.run_dir or run_dir_for(args.seed)
    if args.handler is handle_train_behaviour:
        config = CityLearnSACConfig(seed=args.seed, total_steps=args.total_steps or CityLearnSACConfig.total_steps)
        train_sac(config, run_dir, progress=not args.no_progress)
    for path in export_levels(run_dir):
        manifest = json.loads(path.read_text())
        print(f"{path}: return {manifest['return_mean']:.1f} ± {manifest['return_std']:.1f} kWh saved a week, "
              f"normalized {manifest['normalized']:.1f}")
    return 0


def handle_export_behaviour(args) -> int:
    if args.env_id == "citylearn":
        return train_citylearn_behaviours(args)
    from fedora_tools.behaviour_training import export_behaviours  # reproduction tooling

    for path in export_behaviours(args.env_id, _run_dirs(args)[0], args.out or BEHAVIOURS_DIR, args.episodes):
        print(path)
    return 0


def _add_build_commands(subparsers) -> None:
    build = subparsers.add_parser(
        "build",
        help="build level datasets (Minari format) and, with --spec, a client partition",
        description="Without --spec: build each --levels dataset as Minari id fedora/<env>/<level>-v0 under "
        "$MINARI_DATASETS_PATH (default ~/.minari/datasets). With --spec: build whatever level datasets are missing "
        "or too small, then write client_<k>.npz + manifest.json into --out.",
    )
    build.add_argument("env_id", help="Hopper-v5, HalfCheetah-v5 or Walker2d-v5")
    build.add_argument("--levels", default="random", help="comma-separated levels (without --spec)")
    build.add_argument("--transitions", type=int, default=1_000_000, help="per level dataset (without --spec)")
    build.add_argument("--spec", default=None, help="client mix, e.g. expert=5,medium=5 or expert25-random25")
    build.add_argument("--size", default="5000", help="transitions per client: one number or a comma-separated list")
    build.add_argument("--out", type=Path, default=None, help="partition directory (with --spec)")
    build.add_argument("--seed", type=int, default=0, help="collection and partition seed")
    build.add_argument("--num-envs", type=int, default=16, help="gymnasium vector envs stepped together")
    build.add_argument(
        "--action-noise",
        type=float,
        default=None,
        help="Gaussian noise std on medium/expert actions (default: expert 0.03, HalfCheetah's 0.1; medium 0.05)",
    )
    build.add_argument(
        "--datasets-dir", type=Path, default=None, help="default: $MINARI_DATASETS_PATH or ~/.minari/datasets"
    )
    build.add_argument("--from", dest="sources", action="append", default=[], metavar="[LEVEL=]SOURCE",
                       help="with --spec: read a level's data from a D4RL .hdf5 file or a Minari dataset id or "
                       "directory instead of building it (repeatable; LEVEL= may be left out when the name says it, "
                       "e.g. hopper-medium-replay-v2.hdf5)")
    build.add_argument("--overwrite", action="store_true", help="replace level datasets that already exist")
    build.add_argument("--no-progress", action="store_true", help="no progress bars")
    build.set_defaults(handler=handle_build)

    inspect = subparsers.add_parser(
        "inspect", help="summarise a dataset source: Minari id, .hdf5, .npz or partition dir"
    )
    inspect.add_argument("source", help="a Minari dataset id or directory, a D4RL .hdf5, an .npz or a partition")
    inspect.set_defaults(handler=handle_inspect)


def handle_build(args) -> int:
    started = time.perf_counter()
    if args.spec is None:
        if args.sources:
            raise DatasetError("--from: names the data of a partition's levels, so it needs --spec")
        for level in [level.strip() for level in args.levels.split(",") if level.strip()]:
            dataset_id = mujoco_levels.build_dataset(
                args.env_id,
                level,
                args.transitions,
                seed=args.seed,
                num_envs=args.num_envs,
                action_noise=args.action_noise,
                root=args.datasets_dir,
                overwrite=args.overwrite,
                progress=not args.no_progress,
            )
            print(f"built {dataset_id} in {args.datasets_dir or datasets_root()}")
    else:
        if args.out is None:
            raise DatasetError("--out: a partition directory is needed with --spec")
        try:
            sizes = [int(s) for s in args.size.split(",")]
        except ValueError:
            raise DatasetError(f"--size {args.size!r}: expected a number of transitions per client, or a "
                               "comma-separated list of them") from None
        out = mujoco_levels.build_partition(
            args.env_id,
            args.spec,
            sizes[0] if len(sizes) == 1 else sizes,
            args.out,
            seed=args.seed,
            root=args.datasets_dir,
            num_envs=args.num_envs,
            action_noise=args.action_noise,
            progress=not args.no_progress,
            sources=level_sources(args.sources),
        )
        print(f"wrote partition {out}")
    print(f"took {time.perf_counter() - started:.1f} s")
    return 0


def level_sources(values: list[str]) -> dict[str, str]:
    """``--from`` values -> {level: source}: ``LEVEL=SOURCE``, or a source whose name states its level."""
    sources = {}
    for value in values:
        level, separator, source = value.partition("=")
        if not separator or level not in LEVELS:
            level, source = level_from_name(value, LEVELS), value
            if level is None:
                raise DatasetError(f"--from {value!r}: cannot tell its level from the name; write LEVEL=SOURCE "
                                   f"(levels: {', '.join(LEVELS)})")
        if level in sources:
            raise DatasetError(f"--from {value!r}: level '{level}' already has source {sources[level]!r}")
        sources[level] = source
    return sources


def handle_inspect(args) -> int:
    print(inspect_source(args.source, LEVELS))
    return 0


def main(argv: list[str] | None = None) -> int:
    # SIGTERM and SIGHUP (the terminal closed) unwind like Ctrl-C, so the launcher's cleanup stops every process
    # it started; after a SIGKILL its reaper does (fedora_server/reaper.py).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    signal.signal(signal.SIGHUP, lambda *_: sys.exit(129))
    args = build_parser().parse_args(argv)
    handlers = {"run": run_command, "experiment": experiment_command, "report": report_command, "bench": bench_command, "behaviours": behaviours_command,
                "trajectories": trajectories_command}
    try:
        if args.command in handlers:
            return handlers[args.command](args)
        return args.handler(args)
    except (ConfigError, DatasetError, TaskError, DeviceError) as error:
        if args.debug:
            traceback.print_exc()
        print(f"fedora: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fedora: interrupted; every process this command started has been stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
