"""``fedora data ...``: train behaviour policies, build offline datasets, inspect a dataset source.

The lead wires :func:`add_data_commands` into the ``fedora`` console script; ``python -m common.data_cli``
runs the same commands standalone.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_data_commands(subparsers) -> None:
    """Register ``data`` on the console script's ``subparsers``: ``fedora data train-behaviour|export-behaviour|
    build|inspect``. Each parsed command carries ``args.handler(args) -> exit status``."""
    data = subparsers.add_parser("data", help="offline MuJoCo datasets: behaviour policies, builds, inspection")
    add_data_subcommands(data.add_subparsers(dest="data_command", required=True))


def add_data_subcommands(subparsers) -> None:
    """Register ``train-behaviour``, ``export-behaviour``, ``build`` and ``inspect`` directly on ``subparsers``."""
    from common.behaviour_training import DEFAULT_RUNS_DIR, SUPPORTED_ENVS

    train = subparsers.add_parser("train-behaviour", help="train (or resume) a TD3 behaviour policy online")
    train.add_argument("env_id", choices=SUPPORTED_ENVS)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--total-steps", type=int, default=1_000_000)
    train.add_argument("--run-dir", type=Path, default=None, help=f"default: {DEFAULT_RUNS_DIR}/<env>__td3__<seed>")
    train.add_argument("--eval-every", type=int, default=10_000)
    train.add_argument("--checkpoint-every", type=int, default=10_000)
    train.add_argument("--no-progress", action="store_true")
    train.add_argument("--status", action="store_true", help="print the run's evaluations and exit")
    train.set_defaults(handler=handle_train_behaviour)

    export = subparsers.add_parser("export-behaviour", help="copy a run's expert/medium actors into behaviours/")
    export.add_argument("env_id", choices=SUPPORTED_ENVS)
    export.add_argument("--seed", type=int, default=0)
    export.add_argument("--run-dir", type=Path, default=None)
    export.add_argument("--out", type=Path, default=None, help="default: the repository's behaviours/")
    export.add_argument("--episodes", type=int, default=10)
    export.add_argument("--with-medium-replay", action="store_true", help="also copy the medium-replay buffer (large)")
    export.set_defaults(handler=handle_export_behaviour)

    _add_build_commands(subparsers)


def _run_dir(args) -> Path:
    from common.behaviour_training import DEFAULT_RUNS_DIR

    return args.run_dir or DEFAULT_RUNS_DIR / f"{args.env_id}__td3__{args.seed}"


def handle_train_behaviour(args) -> int:
    from common.behaviour_training import BehaviourTrainingConfig, read_evaluations, read_state, train_behaviour

    run_dir = _run_dir(args)
    if args.status:
        state, evaluations = read_state(run_dir), read_evaluations(run_dir)
        if state is None and not evaluations:
            print(f"{run_dir}: no run yet")
            return 1
        if state is None:
            print(f"{run_dir}: no checkpoint yet (the first is at step {args.checkpoint_every})")
        else:
            print(f"{run_dir}: checkpoint at step {state['checkpoint_step']}, medium step {state['medium_step']}")
        for record in evaluations:
            print(f"  step {record['step']:>8}  return {record['return_mean']:9.1f} ± {record['return_std']:.1f}")
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    config = BehaviourTrainingConfig(
        env_id=args.env_id,
        seed=args.seed,
        total_steps=args.total_steps,
        eval_every=args.eval_every,
        checkpoint_every=args.checkpoint_every,
    )
    train_behaviour(config, run_dir, progress=not args.no_progress)
    print(f"{run_dir}: done")
    return 0


def handle_export_behaviour(args) -> int:
    from common.behaviour_training import export_behaviours

    out = args.out or Path(__file__).resolve().parent.parent / "behaviours"
    for path in export_behaviours(
        args.env_id, _run_dir(args), out, eval_episodes=args.episodes, with_medium_replay=args.with_medium_replay
    ):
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
    build.add_argument("--seed", type=int, default=0)
    build.add_argument("--num-envs", type=int, default=16, help="gymnasium vector envs stepped together")
    build.add_argument(
        "--action-noise",
        type=float,
        default=None,
        help="Gaussian noise std on medium/expert actions (default: expert 0.03, medium 0.05)",
    )
    build.add_argument(
        "--datasets-dir", type=Path, default=None, help="default: $MINARI_DATASETS_PATH or ~/.minari/datasets"
    )
    build.add_argument("--overwrite", action="store_true", help="replace level datasets that already exist")
    build.add_argument("--no-progress", action="store_true")
    build.set_defaults(handler=handle_build)

    inspect = subparsers.add_parser(
        "inspect", help="summarise a dataset source: Minari id, .hdf5, .npz or partition dir"
    )
    inspect.add_argument("source")
    inspect.set_defaults(handler=handle_inspect)


def handle_build(args) -> int:
    import time

    from common import mujoco_data

    started = time.perf_counter()
    if args.spec is None:
        for level in [level.strip() for level in args.levels.split(",") if level.strip()]:
            dataset_id = mujoco_data.build_dataset(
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
            print(f"built {dataset_id} in {args.datasets_dir or mujoco_data.datasets_root()}")
    else:
        if args.out is None:
            raise mujoco_data.DatasetError("--out: a partition directory is needed with --spec")
        sizes = [int(s) for s in args.size.split(",")]
        out = mujoco_data.build_partition(
            args.env_id,
            args.spec,
            sizes[0] if len(sizes) == 1 else sizes,
            args.out,
            seed=args.seed,
            root=args.datasets_dir,
            num_envs=args.num_envs,
            action_noise=args.action_noise,
            progress=not args.no_progress,
        )
        print(f"wrote partition {out}")
    print(f"took {time.perf_counter() - started:.1f} s")
    return 0


def handle_inspect(args) -> int:
    from common import mujoco_data

    print(mujoco_data.inspect_source(args.source))
    return 0


def main(argv: list[str] | None = None) -> int:
    from common.data import DatasetError

    parser = argparse.ArgumentParser(prog="fedora data", description=__doc__)
    add_data_subcommands(parser.add_subparsers(dest="data_command", required=True))
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except DatasetError as error:  # bad input: one clear line, no traceback
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
