"""MuJoCo level datasets and client partitions, built from the committed behaviour policies.

A level dataset is whole episodes of one behaviour policy, stored as Minari dataset
``fedora/<family>/<level>-v0`` (another seed's: :func:`dataset_id_for`) under ``$MINARI_DATASETS_PATH`` with its
key (``provenance.json``: :func:`level_provenance`); a partition cuts disjoint whole-episode client datasets from
them (:func:`common.data.partitions.partition_episodes`), or from D4RL / Minari files on disk, and records its own
key. A cached dataset whose key differs from the one asked for is rebuilt. ``medium-replay`` is D4RL's: what
the behaviour training saw up to the medium checkpoint, rolled out from its committed snapshots (:mod:`.replay`).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from common.algorithm.device import torch_threads
from common.data.formats import (
    DatasetExists,
    Episode,
    dataset_dir,
    datasets_root,
    episodes_to_dataset,
    load_minari,
    load_source,
    read_minari_metadata,
    write_minari_dataset,
)
from common.data.partitions import episode_bounds, partition_episodes, write_partition
from common.data.provenance import (
    describe_difference,
    file_sha256,
    files_sha256,
    read_provenance,
    simulator_versions,
)
from common.data.transitions import DATASET_FIELDS, DatasetError, TransitionDataset, check_action_bounds, validate
from common.tasks.actors import action_bounds
from common.tasks.mujoco.policies import (
    BEHAVIOURS_DIR,
    ENV_FAMILIES,
    check_level,
    committed_file,
    load_behaviour_policy,
    reference_returns,
    resolve_env_id,
)
from common.tasks.mujoco.replay import rollout_snapshots, snapshot_schedule

DATASET_NAMESPACE = "fedora"  # our built datasets: fedora/<family>/<level>-v0, apart from Farama's mujoco/...
# Where `fedora data train-behaviour` keeps its runs (relative to the working directory unless set).
BEHAVIOUR_RUNS_DIR = Path(os.environ.get("FEDORA_BEHAVIOUR_RUNS", ".behaviour-runs"))

# Gaussian action-noise std per level when none is given, chosen on Hopper-v5 (28k-transition builds) with the
# earlier stable-baselines3 TD3 policies. That expert was fragile under noise (dataset return 3085 noise-free, 3078
# at 0.03, 2944 at 0.05, 2762 at 0.1), yet noise-free data teach an offline learner nothing about recovering:
# centralized TD3-BC, 100k steps on 50k expert transitions, ended at 34.8 normalized on noise-free data
# (evaluations swinging 31-93) and at 100.1 on 0.03 data. That medium policy fell at varied times by itself and
# noise 0.1 *raised* its return (1158 noise-free, 1154 at 0.05, 1325 at 0.1), so it got 0.05. The TQC policies
# committed since, noise-free / 0.03 / 0.05 / 0.1 (10k-transition builds): Hopper expert 3240 / 3256 / 3259 / 2554,
# medium 1055 / 1124 / 1123 / 1157 (0.34 of the expert's at 0.05); HalfCheetah expert 10218 / 10000 / 9843 / 9081,
# medium 3392 / 3351 / 3240 / 3217; Walker2d expert 4520 / 4545 / 4512 / 4492, medium 2277 / 2126 / 1773 / 2292.
DEFAULT_ACTION_NOISE = {"expert": 0.03, "medium": 0.05}
# Where a task's expert data need more: centralized TD3-BC on 50k HalfCheetah expert transitions at 0.03 stayed
# at or below 17.0 normalized in 100k steps (two runs), the expert's near-deterministic gait leaving the critic
# no neighbouring actions to rank; at 0.1 (dataset return about 0.9 of the noise-free expert's, as D4RL's
# halfcheetah-expert, samples of a stochastic SAC policy, is of its reference) its best evaluations in 300k
# steps were 90.5 and 93.5 (two seeds; docs/measurements.md).
TASK_ACTION_NOISE = {"HalfCheetah-v5": {"expert": 0.1}}
# Part of every level dataset's key: bump it when a change to the collection code changes the data it makes.
COLLECTION_VERSION = 1


# The paper's client mixes (level -> number of clients).
PAPER_MIXES = {
    "expert5-medium5": {"expert": 5, "medium": 5},
    "expert25-medium25": {"expert": 25, "medium": 25},
    "expert25-random25": {"expert": 25, "random": 25},
    "expert12-medium12-random14-medium-replay12": {"expert": 12, "medium": 12, "random": 14, "medium-replay": 12},
}


def dataset_id_for(env_id: str, level: str, seed: int = 0) -> str:
    """``fedora/<family>/<level>-v0`` for seed 0, ``fedora/<family>/seed-<seed>/<level>-v0`` for another: one
    cache per seed, so a grid's seeds, run side by side, neither rebuild nor replace one another's."""
    namespace = f"{DATASET_NAMESPACE}/{ENV_FAMILIES[resolve_env_id(env_id)]}" + (f"/seed-{seed}" if seed else "")
    return f"{namespace}/{check_level(level)}-v0"


def _progress(total: int, desc: str, enabled: bool) -> tqdm | None:
    return tqdm(total=total, desc=desc, unit="step", mininterval=1.0) if enabled else None


def collect_episodes(
    env_id: str,
    level: str,
    transitions: int,
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
) -> list[Episode]:
    """Whole episodes, at least ``transitions`` steps in all, from the level's behaviour policy run in a
    gymnasium vector env. Deterministic in ``seed``: env ``i`` is reset with ``seed + i``, actions and noise
    come from generators seeded with ``seed``. Each episode: ``observations`` [T+1], ``actions``, ``rewards``,
    ``terminations``, ``truncations`` [T] (terminations and truncations kept apart)."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    if level == "medium-replay":
        return replay_episodes(env_id, seed, behaviours_dir)
    with torch_threads(1):  # batches of num_envs rows: extra threads only spin, 3x slower on a busy machine
        return _collect(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)


def level_action_noise(env_id: str, level: str, action_noise: float | None) -> float:
    """The noise std a level is collected with: ``action_noise`` if given, else the task's
    :data:`TASK_ACTION_NOISE` or :data:`DEFAULT_ACTION_NOISE`."""
    if level not in DEFAULT_ACTION_NOISE:
        return 0.0  # random actions need none; medium-replay is replayed, not collected
    if action_noise is not None:
        return float(action_noise)
    return TASK_ACTION_NOISE.get(env_id, {}).get(level, DEFAULT_ACTION_NOISE[level])


def _collect(
    env_id: str,
    level: str,
    transitions: int,
    seed: int,
    num_envs: int,
    action_noise: float | None,
    behaviours_dir: str | Path | None,
    progress: bool,
) -> list[Episode]:
    action_noise = level_action_noise(env_id, level, action_noise)

    policy = load_behaviour_policy(env_id, level, behaviours_dir, seed=seed)
    noise_rng = np.random.default_rng(seed + 1)
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id) for _ in range(num_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    low, high = action_bounds(envs.single_action_space)
    observations, _ = envs.reset(seed=seed)
    running: list[dict[str, list[Any]]] = [
        {"observations": [observations[i].copy()], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        for i in range(num_envs)
    ]
    episodes: list[dict[str, np.ndarray]] = []
    collected = 0
    bar = _progress(transitions, f"{env_id} {level}", progress)
    while collected < transitions:
        actions = policy(observations)
        if action_noise > 0:
            actions = np.clip(actions + action_noise * noise_rng.standard_normal(actions.shape), low, high)
        actions = actions.astype(envs.single_action_space.dtype)
        next_observations, rewards, terminations, truncations, infos = envs.step(actions)
        for i in range(num_envs):
            episode = running[i]
            done = bool(terminations[i] or truncations[i])
            episode["observations"].append(infos["final_obs"][i] if done else next_observations[i].copy())
            episode["actions"].append(actions[i])
            episode["rewards"].append(rewards[i])
            episode["terminations"].append(bool(terminations[i]))
            episode["truncations"].append(bool(truncations[i]))
            if done:
                if collected < transitions:
                    episodes.append({key: np.asarray(value) for key, value in episode.items()})
                    collected += len(episode["rewards"])
                    if bar is not None:
                        bar.update(len(episode["rewards"]))
                running[i] = {
                    "observations": [next_observations[i].copy()],
                    "actions": [],
                    "rewards": [],
                    "terminations": [],
                    "truncations": [],
                }
        observations = next_observations
    envs.close()
    if bar is not None:
        bar.close()
    return episodes


def medium_replay_manifest(env_id: str, behaviours_dir: str | Path | None = None) -> tuple[Path, dict]:
    """``behaviours/<env>/medium-replay.json``: the training snapshots to roll out and for how many steps."""
    env_id = resolve_env_id(env_id)
    path = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id / "medium-replay.json"
    if not path.is_file():
        raise DatasetError(
            f"{path}: no medium-replay for {env_id} (`fedora data export-behaviour {env_id}` writes it from a "
            "training run's snapshots)"
        )
    try:
        manifest = json.loads(path.read_text())
        return path, {key: manifest[key] for key in ("env_steps", "learning_starts", "snapshots")}
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None
    except KeyError as error:
        raise DatasetError(f"{path}: missing field {error}") from None


def replay_to_transitions(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """SB3 buffer rows -> D4RL field names: ``terminals`` are dones that were not truncations."""
    dones = arrays["dones"].astype(bool)
    timeouts = arrays["timeouts"].astype(bool)
    return {
        "observations": arrays["observations"].astype(np.float32),
        "actions": arrays["actions"].astype(np.float32),
        "rewards": arrays["rewards"].astype(np.float32),
        "next_observations": arrays["next_observations"].astype(np.float32),
        "terminals": (dones & ~timeouts).astype(np.float32),
        "timeouts": timeouts.astype(np.float32),
    }


def replay_episodes(env_id: str, seed: int = 0, behaviours_dir: str | Path | None = None) -> list[Episode]:
    """D4RL's medium-replay, rolled out from the committed training snapshots (:mod:`.replay`), split into
    episodes in collection order."""
    path, manifest = medium_replay_manifest(env_id, behaviours_dir)
    schedule = snapshot_schedule(path.parent / "medium-replay", manifest["env_steps"])
    if [p.name for _, p in schedule] != list(manifest["snapshots"]):
        raise DatasetError(
            f"{path}: field 'snapshots' lists {manifest['snapshots']}, but "
            f"{path.parent / 'medium-replay'} holds {[p.name for _, p in schedule]}"
        )
    arrays = rollout_snapshots(
        resolve_env_id(env_id), schedule, manifest["env_steps"], manifest["learning_starts"], seed
    )
    rows = replay_to_transitions(arrays)
    dataset = validate(rows, str(path))
    episodes = []
    for start, stop in episode_bounds(dataset):
        episodes.append(
            {
                "observations": np.concatenate(
                    [dataset.observations[start:stop], dataset.next_observations[stop - 1 : stop]]
                ),
                "actions": dataset.actions[start:stop],
                "rewards": dataset.rewards[start:stop],
                "terminations": dataset.terminals[start:stop] > 0,
                # the buffer's final, unfinished episode ends by truncation
                "truncations": (dataset.timeouts[start:stop] > 0)
                | ((np.arange(start, stop) == stop - 1) & (dataset.terminals[start:stop] == 0)),
            }
        )
    return episodes


def behaviour_fingerprint(env_id: str, level: str, behaviours_dir: str | Path | None = None) -> dict:
    """What a level's data come from: the committed policy file's hash (medium-replay: its manifest's and
    snapshots'), or uniform random actions."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    if level == "random":
        return {"policy": "uniform random actions"}
    if level == "medium-replay":
        path, manifest = medium_replay_manifest(env_id, behaviours_dir)
        files = [path, *(path.parent / "medium-replay" / name for name in manifest["snapshots"])]
        return {"file": f"{env_id}/{path.name}", "sha256": files_sha256(files)}
    path = committed_file(env_id, level, ".pt", behaviours_dir)
    return {"file": f"{env_id}/{path.name}", "sha256": file_sha256(path)}


def level_provenance(
    env_id: str,
    level: str,
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
) -> dict:
    """The key of a level dataset: everything its episodes depend on (their number aside: a larger build's
    first episodes are a smaller one's, see :func:`first_episodes`)."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    return {
        "env_id": env_id,
        "level": level,
        "behaviour": behaviour_fingerprint(env_id, level, behaviours_dir),
        "action_noise": level_action_noise(env_id, level, action_noise),
        "seed": int(seed),
        "num_envs": None if level == "medium-replay" else int(num_envs),  # the replay is one env
        "versions": simulator_versions(),
        "collection": COLLECTION_VERSION,
    }


def partition_provenance(
    env_id: str,
    spec: str | Mapping[str, int],
    sizes: int | Sequence[int],
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
) -> dict:
    """The key of a partition: its levels' keys, the spec, the client sizes and the seed."""
    env_id, counts = resolve_env_id(env_id), parse_spec(spec)
    return {
        "env_id": env_id,
        "spec": counts,
        "sizes": _client_sizes(counts, sizes),
        "seed": int(seed),
        "levels": {
            level: level_provenance(env_id, level, seed, num_envs, action_noise, behaviours_dir) for level in counts
        },
    }


def stale_dataset(directory: Path, wanted: dict) -> str | None:
    """Why the level dataset in ``directory`` cannot stand for ``wanted`` (None: it can)."""
    return describe_difference(read_provenance(directory), wanted)


def build_dataset(
    env_id: str,
    level: str,
    transitions: int,
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    root: str | Path | None = None,
    overwrite: bool = False,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
) -> str:
    """Collect whole episodes (>= ``transitions`` steps) of ``level`` and store them as Minari dataset
    :func:`dataset_id_for` with their key; return the dataset id. ``medium-replay`` rolls out the whole
    committed replay."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    dataset_id = dataset_id_for(env_id, level, seed)
    final = dataset_dir(dataset_id, Path(root) if root else None)
    wanted = level_provenance(env_id, level, seed, num_envs, action_noise, behaviours_dir)
    if final.exists() and not overwrite:  # say so before minutes of collection, not after
        stale = stale_dataset(final, wanted)
        raise DatasetError(
            f"{final}: dataset '{dataset_id}' already exists"
            f"{f' and is stale: {stale}' if stale else ''} (pass overwrite=True / --overwrite)"
        )
    episodes = collect_episodes(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)
    _write_built(env_id, level, dataset_id, episodes, wanted, root, overwrite, behaviours_dir)
    return dataset_id


def _write_built(
    env_id: str,
    level: str,
    dataset_id: str,
    episodes: list[Episode],
    provenance: dict,
    root: str | Path | None,
    overwrite: bool,
    behaviours_dir: str | Path | None,
) -> None:
    try:
        ref_scores = reference_returns(env_id, "v5", behaviours_dir)
    except DatasetError:
        ref_scores = None  # no expert measured yet: the dataset carries no reference scores
    description = _level_description(env_id, level, provenance, behaviours_dir)
    write_minari_dataset(
        dataset_id, episodes, env_id, description, Path(root) if root else None, overwrite, ref_scores, provenance
    )


def _level_description(env_id: str, level: str, provenance: dict, behaviours_dir: str | Path | None) -> str:
    if level == "medium-replay":
        return (
            f"FEDORA medium-replay data for {env_id}: seed {provenance['seed']}, rolled out from "
            f"{medium_replay_manifest(env_id, behaviours_dir)[0]}"
        )
    noise = f", Gaussian action noise std {provenance['action_noise']}" if provenance["action_noise"] else ""
    return f"FEDORA {level} data for {env_id}: seed {provenance['seed']}, {provenance['num_envs']} vector envs{noise}"


def first_episodes(dataset: TransitionDataset, transitions: int) -> TransitionDataset:
    """The dataset's first whole episodes holding >= ``transitions`` steps: what a build of that size collects
    (collection is deterministic and in order), so a partition does not depend on how large a cache grew."""
    for _, stop in episode_bounds(dataset):
        if stop >= transitions:
            return TransitionDataset(**{field: getattr(dataset, field)[:stop] for field in DATASET_FIELDS})
    return dataset


def parse_spec(spec: str | Mapping[str, int]) -> dict[str, int]:
    """``"expert=5,medium=5"``, ``{"expert": 5, "medium": 5}`` or a :data:`PAPER_MIXES` name -> level counts."""
    if isinstance(spec, str):
        if spec in PAPER_MIXES:
            return dict(PAPER_MIXES[spec])
        try:
            spec = {
                level.strip(): int(count)
                for level, count in (part.split("=") for part in spec.split(",") if part.strip())
            }
        except ValueError:
            raise DatasetError(
                f"spec: cannot parse '{spec}' (expected e.g. 'expert=5,medium=5' or one of {', '.join(PAPER_MIXES)})"
            ) from None
    counts = {}
    for level, count in spec.items():
        check_level(level)
        if int(count) < 0:
            raise DatasetError(f"spec: level '{level}' has {count} clients, expected a count >= 0")
        counts[level] = int(count)
    if sum(counts.values()) == 0:
        raise DatasetError("spec: no clients (every level count is 0)")
    return counts


def client_levels(spec: str | Mapping[str, int]) -> list[str]:
    """The level of each client, in client order (levels in the spec's order)."""
    return [level for level, count in parse_spec(spec).items() for _ in range(count)]


def _check_dims(dataset: TransitionDataset, env_id: str, source: str) -> None:
    env = gym.make(env_id)
    obs_dim, action_dim = int(np.prod(env.observation_space.shape or ())), int(np.prod(env.action_space.shape or ()))
    env.close()
    if (dataset.obs_dim, dataset.action_dim) != (obs_dim, action_dim):
        raise DatasetError(
            f"{source}: obs dim {dataset.obs_dim}, action dim {dataset.action_dim}, but {env_id} has "
            f"{obs_dim} and {action_dim}"
        )
    check_action_bounds(dataset, *action_bounds(env.action_space), source)


def _client_sizes(counts: Mapping[str, int], sizes: int | Sequence[int]) -> list[int]:
    levels = client_levels(counts)
    size_list = [int(sizes)] * len(levels) if isinstance(sizes, int | np.integer) else [int(s) for s in sizes]
    if len(size_list) != len(levels):
        raise DatasetError(f"sizes: {len(size_list)} sizes given for {len(levels)} clients")
    return size_list


def source_provenance(source: str | Path) -> dict:
    """The key of a dataset read from elsewhere (D4RL HDF5, Minari dataset): its files' hash."""
    path = Path(source)
    if not path.exists():
        path = dataset_dir(str(source))  # a Minari id
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    return {"source": str(source), "sha256": files_sha256(files)}


def _built_level(
    env_id: str,
    level: str,
    needed: int,
    wanted: dict,
    root_path: Path,
    num_envs: int,
    action_noise: float | None,
    behaviours_dir: str | Path | None,
    progress: bool,
) -> tuple[TransitionDataset, dict]:
    """The level's cached Minari dataset, (re)built when missing, too small or stale; cut to what a build of
    ``needed`` transitions holds."""
    dataset_id = dataset_id_for(env_id, level, wanted["seed"])
    directory = root_path / dataset_id
    present = (directory / "data" / "metadata.json").is_file()
    stale = stale_dataset(directory, wanted) if present else None
    dataset = load_minari(directory) if present and not stale else None
    if stale:
        print(f"{directory}: rebuilding, the cached dataset is stale: {stale}", file=sys.stderr)
    if dataset is None or (len(dataset) < needed and level != "medium-replay"):  # medium-replay: the whole replay
        episodes = collect_episodes(
            env_id, level, needed, wanted["seed"], num_envs, action_noise, behaviours_dir, progress
        )
        try:
            _write_built(env_id, level, dataset_id, episodes, wanted, root_path, present, behaviours_dir)
        except DatasetExists:
            pass  # a twin process (same level and seed) cached it after our check; ours are the same episodes
        dataset = episodes_to_dataset(episodes, dataset_id)  # what was collected, without re-reading the cache
        description: str | None = _level_description(env_id, level, wanted, behaviours_dir)
    else:
        description = read_minari_metadata(directory / "data").get("description")
    if level != "medium-replay":
        dataset = first_episodes(dataset, needed)
    return dataset, {"dataset_id": dataset_id, "description": description, "transitions": len(dataset)}


def build_partition(
    env_id: str,
    spec: str | Mapping[str, int],
    sizes: int | Sequence[int],
    out_dir: str | Path,
    seed: int = 0,
    root: str | Path | None = None,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
    sources: Mapping[str, str | Path] | None = None,
) -> Path:
    """Load each level's data, partition, write the partition with its key (``provenance`` in the manifest).
    A level named in ``sources`` is read from there (a D4RL HDF5 file, a Minari dataset id or directory: the
    paper's exact data); the others are the cached Minari level datasets, built when missing, too small or
    stale."""
    env_id, counts = resolve_env_id(env_id), parse_spec(spec)
    sources = dict(sources or {})
    unknown = sorted(set(sources) - set(counts))
    if unknown:
        raise DatasetError(f"from: level(s) {', '.join(unknown)} have a source but no clients in the spec {counts}")
    levels, size_list = client_levels(counts), _client_sizes(counts, sizes)
    root_path = Path(root) if root else datasets_root()
    datasets_by_level, described, level_keys = {}, {}, {}
    for level in counts:
        if level in sources:
            dataset = load_source(sources[level])
            _check_dims(dataset, env_id, str(sources[level]))
            datasets_by_level[level] = dataset
            level_keys[level] = source_provenance(sources[level])
            described[level] = {"source": str(sources[level]), "transitions": len(dataset)}
            continue
        wanted = level_provenance(env_id, level, seed, num_envs, action_noise, behaviours_dir)
        level_keys[level] = wanted
        slack = counts[level] * 500  # whole episodes: each client may overshoot its size by up to half an episode
        needed = sum(s for lv, s in zip(levels, size_list) if lv == level) + slack
        datasets_by_level[level], described[level] = _built_level(
            env_id, level, needed, wanted, root_path, num_envs, action_noise, behaviours_dir, progress
        )
    clients = partition_episodes(datasets_by_level, levels, size_list, seed)
    key = {"env_id": env_id, "spec": counts, "sizes": size_list, "seed": int(seed), "levels": level_keys}
    # (the key partition_provenance() computes for a partition without sources)
    metadata = {
        "env_id": env_id,
        "spec": counts,
        "sizes": size_list,
        "seed": seed,
        "sources": described,
        "datasets_root": str(root_path),
        "provenance": key,
    }
    return write_partition(clients, levels, out_dir, metadata)
