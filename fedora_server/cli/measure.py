"""``fedora bench`` (local-update speed), ``fedora behaviours`` (behaviour policies' returns) and
``fedora trajectories`` (TurtleBot paths of several runs' final policies)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from common.algorithm.batched import PRECISIONS
from common.algorithm.device import BF16_EMULATED
from common.runs.benchmark import ENGINES, benchmark_local_update
from common.runs.compare import plot_compared_runs
from common.runs.config import ConfigError, ExperimentConfig
from common.tasks import available_tasks, get_task
from common.tasks.base import evaluate_behaviour, normalized_score
from common.tasks.citylearn import TRAINED_LEVELS, CityLearnTask
from common.tasks.citylearn import load_manifest as load_citylearn_manifest
from common.tasks.citylearn import load_payload as load_citylearn_payload
from common.tasks.mujoco import MujocoTask
from common.tasks.mujoco.policies import LEVELS, committed_levels, load_behaviour_policy
from common.tasks.plugins import installed_entry_points, load_plugin
from fedora_server.cli.arguments import positive_int


def add_commands(commands: argparse._SubParsersAction) -> None:
    tasks = commands.add_parser("tasks", help="list the tasks a config may name: built-in, offline, installed plugins")
    tasks.set_defaults(handler=tasks_command)
    bench = commands.add_parser(
        "bench", help="local-update steps/s of the full FEDORA loss (Hopper-sized nets, batch 256, |D_i| 5000)"
    )
    bench.add_argument("--steps", type=positive_int, default=2000, help="local steps timed, per client")
    bench.add_argument("--warmup", type=positive_int, default=200, help="untimed local steps first, per client")
    bench.add_argument("--clients", type=positive_int, default=1, help="clients updated in one round")
    bench.add_argument(
        "--engine",
        choices=ENGINES,
        default="single",
        help="single: one learner per client, in turn; batched: all clients as one computation",
    )
    bench.add_argument(
        "--precision",
        choices=PRECISIONS,
        default="fp32",
        help="bf16: matmuls under autocast (batched engine only); state and losses stay fp32",
    )
    bench.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    bench.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="torch CPU threads (default: the cores other processes leave idle)",
    )
    bench.add_argument("--obs-dim", type=positive_int, default=11, help="observation width (Hopper: 11)")
    bench.add_argument("--action-dim", type=positive_int, default=3, help="action width (Hopper: 3)")
    bench.add_argument("--json", action="store_true", help="end with one JSON line of the measurement")
    bench.set_defaults(handler=bench_command)

    behaviours = commands.add_parser("behaviours", help="measure the behaviour policies' returns")
    behaviours.add_argument(
        "task",
        nargs="?",
        default=ExperimentConfig().task,
        help="turtlebot (default), pendulum, hopper, halfcheetah or walker2d",
    )
    behaviours.add_argument(
        "--episodes",
        type=positive_int,
        default=100,
        help="episodes per behaviour (scripted tasks; a MuJoCo task prints the returns its committed manifests record)",
    )
    behaviours.set_defaults(handler=behaviours_command)

    trajectories = commands.add_parser(
        "trajectories", help="TurtleBot: one trajectory plot of the behaviours and several runs' final policies"
    )
    trajectories.add_argument(
        "run_dirs",
        nargs="+",
        type=Path,
        metavar="RUN_DIR",
        help="finished TurtleBot runs (FEDORA and baselines) to draw together",
    )
    trajectories.add_argument("--out", type=Path, default=Path("trajectories-compared.png"), help="the PNG to write")
    trajectories.set_defaults(handler=trajectories_command)


def bench_command(args: argparse.Namespace) -> int:
    try:
        result = benchmark_local_update(
            steps=args.steps,
            clients=args.clients,
            engine=args.engine,
            precision=args.precision,
            obs_dim=args.obs_dim,
            action_dim=args.action_dim,
            device=args.device,
            threads=args.threads,
            warmup=args.warmup,
        )
    except (ValueError, RuntimeError) as error:  # an unknown device, a missing CUDA, bf16 on the single engine
        raise ConfigError(f"bench: {error}") from None
    print(
        f"FEDORA local update, {result['clients']} client(s), {result['engine']} engine, {result['precision']}, "
        f"obs {args.obs_dim}, act {args.action_dim}, batch {result['batch_size']}, {result['device']} "
        f"({result['threads']} threads): {result['client_steps_per_s']:.1f} client steps/s "
        f"({result['steps']} steps per client in {result['seconds']:.2f} s) on {result['processor']}"
    )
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
        print(
            f"{task.name} {level:>14}: return {stats.mean_return:9.2f} ± {stats.std_return:7.2f}, "
            f"success {stats.success_rate:.0%}, collision {stats.collision_rate:.0%} "
            f"({args.episodes} episodes)"
        )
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
        print(
            f"{task.name} {level:>14}: return {manifest['return_mean']:8.1f}{spread} "
            f"({episodes} episodes, {manifest.get('algorithm', '?')}{steps}); normalized "
            f"{normalized['d4rl']:6.1f} D4RL, {v5}"
        )
    missing = [level for level in LEVELS if level not in {m["level"] for m in levels}]
    if missing:
        print(f"{task.name}: not committed yet: {', '.join(missing)}")


def print_citylearn_behaviours(task: CityLearnTask) -> None:
    references = task.reference_returns(Path())
    for level in task.levels:
        manifest = load_citylearn_manifest(level)
        if level in TRAINED_LEVELS:
            load_citylearn_payload(level)  # the policy itself is there and readable, not just its manifest
        steps = f", SAC step {manifest['env_steps']}" if "env_steps" in manifest else ""
        print(
            f"{task.name} {level:>7}: {manifest['return_mean']:8.1f} ± {manifest['return_std']:6.1f} kWh saved a "
            f"week ({manifest['weeks']} weeks{steps}); "
            f"normalized {normalized_score(manifest['return_mean'], references):6.1f}"
        )


def trajectories_command(args: argparse.Namespace) -> int:
    labels = plot_compared_runs(args.run_dirs, args.out)
    print(f"{args.out}: behaviours and {', '.join(labels)}")
    return 0


def tasks_command(args: argparse.Namespace) -> int:
    """Each task by name and where it comes from (an installed plugin is loaded, so a broken one says so)."""
    plugins = installed_entry_points()
    for name in available_tasks():
        if name == "offline":
            print(f"{name:>12}  your own datasets, no simulator (client_datasets, action_low/action_high)")
        elif name in plugins:
            task = load_plugin(plugins[name])
            source = plugins[name].dist.name if plugins[name].dist else "?"
            print(
                f"{name:>12}  plugin {plugins[name].value} ({source}): {task.env_id}, levels {', '.join(task.levels)}"
            )
        else:
            print(f"{name:>12}  built-in: {get_task(name).env_id}")
    return 0
