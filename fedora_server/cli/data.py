"""``fedora data train-behaviour|export-behaviour|build|inspect``: MuJoCo (and CityLearn) behaviour policies and
offline datasets."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from common.data.formats import datasets_root
from common.data.inspect import inspect_source, level_from_name
from common.data.transitions import DatasetError
from common.tasks.mujoco import levels as mujoco_levels
from common.tasks.mujoco.policies import BEHAVIOURS_DIR, ENV_FAMILIES, LEVELS
from fedora_server.cli.arguments import positive_int


def add_commands(commands: argparse._SubParsersAction) -> None:
    data = commands.add_parser("data", help="offline MuJoCo datasets: behaviour policies, builds, inspection")
    add_data_commands(data.add_subparsers(dest="data_command", required=True))


def add_data_commands(subparsers) -> None:
    """``fedora data train-behaviour|export-behaviour|build|inspect``; each carries ``args.handler``."""
    supported_envs = tuple(ENV_FAMILIES)

    train = subparsers.add_parser(
        "train-behaviour",
        help="train (or resume) a TQC behaviour policy online; citylearn: train SAC and export its levels",
    )
    train.add_argument("env_id", choices=(*supported_envs, "citylearn"), help="the MuJoCo environment, or citylearn")
    train.add_argument("--seed", type=int, default=0, help="training seed (also names the run directories)")
    train.add_argument(
        "--total-steps",
        type=positive_int,
        default=None,
        help="environment steps in all (default: 1000000; citylearn: 40500)",
    )
    train.add_argument(
        "--run-dir", type=Path, default=None, help="committed state (default: behaviour-training/<env> in the checkout)"
    )
    train.add_argument(
        "--local-dir",
        type=Path,
        default=None,
        help=f"the replay buffer (default: {mujoco_levels.BEHAVIOUR_RUNS_DIR}/<env>__tqc__<seed>)",
    )
    train.add_argument("--eval-every", type=positive_int, default=10_000, help="steps between evaluations")
    train.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=10_000,
        help="steps between resumable checkpoints (learner state and replay buffer)",
    )
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--status", action="store_true", help="print the run's evaluations and exit")
    train.set_defaults(handler=handle_train_behaviour)

    export = subparsers.add_parser(
        "export-behaviour", help="copy a run's expert/medium actors and medium-replay snapshots into behaviours/"
    )
    export.add_argument("env_id", choices=(*supported_envs, "citylearn"), help="the MuJoCo environment, or citylearn")
    export.add_argument("--seed", type=int, default=0, help="the training run's seed")
    export.add_argument("--run-dir", type=Path, default=None, help="the training run (default: as train-behaviour)")
    export.add_argument("--out", type=Path, default=None, help=f"default: {BEHAVIOURS_DIR}")
    export.add_argument("--episodes", type=positive_int, default=20, help="fresh episodes measuring each level")
    export.add_argument("--no-progress", action="store_true", help="no progress lines")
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
            print(
                f"{run_dir}: checkpoint at step {state['checkpoint_step']}, "
                f"fine snapshots until step {state['fine_snapshots_until']}"
            )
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
    from fedora_tools.citylearn_behaviours import (
        CityLearnSACConfig,
        export_levels,
        run_dir_for,
        train_sac,
    )

    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    run_dir = args.run_dir or run_dir_for(args.seed)
    if args.handler is handle_train_behaviour:
        config = CityLearnSACConfig(seed=args.seed, total_steps=args.total_steps or CityLearnSACConfig.total_steps)
        train_sac(config, run_dir, progress=not args.no_progress)
    for path in export_levels(run_dir, progress=not args.no_progress):
        manifest = json.loads(path.read_text())
        print(
            f"{path}: return {manifest['return_mean']:.1f} ± {manifest['return_std']:.1f} kWh saved a week, "
            f"normalized {manifest['normalized']:.1f}"
        )
    return 0


def handle_export_behaviour(args) -> int:
    if args.env_id == "citylearn":
        return train_citylearn_behaviours(args)
    from fedora_tools.behaviour_training import export_behaviours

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
    build.add_argument(
        "--from",
        dest="sources",
        action="append",
        default=[],
        metavar="[LEVEL=]SOURCE",
        help="with --spec: read a level's data from a D4RL .hdf5 file or a Minari dataset id or "
        "directory instead of building it (repeatable; LEVEL= may be left out when the name says it, "
        "e.g. hopper-medium-replay-v2.hdf5)",
    )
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
            raise DatasetError(
                f"--size {args.size!r}: expected a number of transitions per client, or a comma-separated list of them"
            ) from None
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
                raise DatasetError(
                    f"--from {value!r}: cannot tell its level from the name; write LEVEL=SOURCE "
                    f"(levels: {', '.join(LEVELS)})"
                )
        if level in sources:
            raise DatasetError(f"--from {value!r}: level '{level}' already has source {sources[level]!r}")
        sources[level] = source
    return sources


def handle_inspect(args) -> int:
    print(inspect_source(args.source, LEVELS))
    return 0
