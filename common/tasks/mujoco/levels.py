"""MuJoCo level datasets and client partitions, built from the committed behaviour policies.

A level dataset is whole episodes of one behaviour policy, stored as Minari dataset
``fedora/<family>/<level>-v0`` under ``$MINARI_DATASETS_PATH``; a partition cuts disjoint
whole-episode client datasets from them (:func:`common.data.partitions.partition_episodes`).
``medium-replay`` is D4RL's: the behaviour training's replay buffer up to the medium checkpoint.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from common.data.formats import (
    Episode,
    dataset_dir,
    datasets_root,
    episodes_to_dataset,
    load_minari,
    read_minari_metadata,
    write_minari_dataset,
)
from common.data.partitions import episode_bounds, partition_episodes, write_partition
from common.data.transitions import DatasetError, validate
from common.tasks.mujoco.replay import rollout_snapshots, snapshot_schedule
from common.tasks.mujoco.policies import (
    BEHAVIOURS_DIR,
    ENV_FAMILIES,
    check_level,
    load_behaviour_policy,
    reference_returns,
    resolve_env_id,
)

DATASET_NAMESPACE = "fedora"  # our built datasets: fedora/<family>/<level>-v0, apart from Farama's mujoco/...
# Where `fedora data train-behaviour` keeps its runs (relative to the working directory unless set).
BEHAVIOUR_RUNS_DIR = Path(os.environ.get("FEDORA_BEHAVIOUR_RUNS", ".behaviour-runs"))

# Gaussian action-noise std per level when none is given, chosen on Hopper-v5 (28k-transition builds). The TD3
# expert is fragile under noise (dataset return 3085 noise-free, 3078 at 0.03, 2944 at 0.05, 2762 at 0.1), yet
# noise-free data teach an offline learner nothing about recovering: centralized TD3-BC, 100k steps on 50k expert
# transitions, ended at 34.8 normalized on noise-free data (evaluations swinging 31-93) and at 100.1 on 0.03 data.
# The medium policy falls at varied times by itself and noise 0.1 *raises* its return (1158 noise-free, 1154 at
# 0.05, 1325 at 0.1: 0.43 of the expert's), so it gets 0.05 and stays near a third of the expert (0.37).
DEFAULT_ACTION_NOISE = {"expert": 0.03, "medium": 0.05}


# The paper's client mixes (level -> number of clients).
PAPER_MIXES = {
    "expert5-medium5": {"expert": 5, "medium": 5},
    "expert25-medium25": {"expert": 25, "medium": 25},
    "expert25-random25": {"expert": 25, "random": 25},
    "expert12-medium12-random14-medium-replay12": {"expert": 12, "medium": 12, "random": 14, "medium-replay": 12},
}


def dataset_id_for(env_id: str, level: str) -> str:
    return f"{DATASET_NAMESPACE}/{ENV_FAMILIES[resolve_env_id(env_id)]}/{check_level(level)}-v0"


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
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batches of num_envs rows: extra threads only spin, 3x slower on a busy machine
    try:
        return _collect(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)
    finally:
        torch.set_num_threads(threads)


def level_action_noise(level: str, action_noise: float | None) -> float:
    """The noise std a level is collected with: ``action_noise`` if given, else :data:`DEFAULT_ACTION_NOISE`."""
    if level not in DEFAULT_ACTION_NOISE:
        return 0.0  # random actions need none; medium-replay is replayed, not collected
    return DEFAULT_ACTION_NOISE[level] if action_noise is None else float(action_noise)


def _collect(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress):
    action_noise = level_action_noise(level, action_noise)

    policy = load_behaviour_policy(env_id, level, behaviours_dir, seed=seed)
    noise_rng = np.random.default_rng(seed + 1)
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id) for _ in range(num_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    low, high = envs.single_action_space.low, envs.single_action_space.high
    observations, _ = envs.reset(seed=seed)
    running = [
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
        raise DatasetError(f"{path}: field 'snapshots' lists {manifest['snapshots']}, but "
                           f"{path.parent / 'medium-replay'} holds {[p.name for _, p in schedule]}")
    arrays = rollout_snapshots(resolve_env_id(env_id), schedule, manifest["env_steps"], manifest["learning_starts"], seed)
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
    ``fedora/<family>/<level>-v0``; return the dataset id. ``medium-replay`` converts the whole saved buffer."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    dataset_id = dataset_id_for(env_id, level)
    final = dataset_dir(dataset_id, Path(root) if root else None)
    if final.exists() and not overwrite:  # say so before minutes of collection, not after
        raise DatasetError(f"{final}: dataset '{dataset_id}' already exists (pass overwrite=True / --overwrite)")
    episodes = collect_episodes(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)
    _write_built(env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root, overwrite, behaviours_dir)
    return dataset_id


def _write_built(
    env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root, overwrite, behaviours_dir
) -> None:
    try:
        ref_scores = reference_returns(env_id, "v5", behaviours_dir)
    except DatasetError:
        ref_scores = None  # no expert measured yet: the dataset carries no reference scores
    action_noise = level_action_noise(level, action_noise)
    noise = f", Gaussian action noise std {action_noise}" if action_noise else ""
    description = f"FEDORA {level} data for {env_id}: seed {seed}, {num_envs} vector envs{noise}"
    if level == "medium-replay":
        description = (f"FEDORA medium-replay data for {env_id}: seed {seed}, rolled out from "
                       f"{medium_replay_manifest(env_id, behaviours_dir)[0]}")
    write_minari_dataset(dataset_id, episodes, env_id, description, Path(root) if root else None, overwrite, ref_scores)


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
) -> Path:
    """Load (building when missing or too small) each level's Minari dataset, partition, write the partition."""
    env_id, counts = resolve_env_id(env_id), parse_spec(spec)
    levels = client_levels(counts)
    size_list = [int(sizes)] * len(levels) if np.isscalar(sizes) else [int(s) for s in sizes]
    if len(size_list) != len(levels):
        raise DatasetError(f"sizes: {len(size_list)} sizes given for {len(levels)} clients")
    root_path = Path(root) if root else datasets_root()
    datasets_by_level, sources = {}, {}
    for level in counts:
        needed = sum(s for lv, s in zip(levels, size_list) if lv == level)
        dataset_id = dataset_id_for(env_id, level)
        present = (root_path / dataset_id / "data" / "metadata.json").is_file()
        dataset = load_minari(root_path / dataset_id) if present else None
        slack = counts[level] * 500  # whole episodes: each client may overshoot its size by up to half an episode
        too_small = dataset is not None and len(dataset) < needed + slack and level != "medium-replay"
        if dataset is None or too_small:  # medium-replay is the whole saved buffer, whatever its size
            episodes = collect_episodes(
                env_id, level, needed + slack, seed, num_envs, action_noise, behaviours_dir, progress
            )
            _write_built(
                env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root_path, too_small, behaviours_dir
            )
            dataset = episodes_to_dataset(episodes, dataset_id)  # what was just written, without re-reading it
        datasets_by_level[level] = dataset
        description = read_minari_metadata(root_path / dataset_id / "data").get("description")
        sources[level] = {"dataset_id": dataset_id, "description": description, "transitions": len(dataset)}
    clients = partition_episodes(datasets_by_level, levels, size_list, seed)
    metadata = {
        "env_id": env_id,
        "spec": counts,
        "sizes": size_list,
        "seed": seed,
        "sources": sources,
        "datasets_root": str(root_path),
    }
    return write_partition(clients, levels, out_dir, metadata)
