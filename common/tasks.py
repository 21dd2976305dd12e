"""Tasks: an environment, its behaviour policies, and how clients' private datasets are made from them.

A task's built-in datasets are collected once (seeded) into a cache directory
and reused: client k of level L always gets the same transitions for the same
seed. The level of each client is written only to the partition's
``manifest.json`` (for reporting); the client sees just its ``.npz`` file.

The MuJoCo tasks (``hopper``, ``halfcheetah``, ``walker2d``) take their data
from :mod:`common.mujoco_data` instead: whole episodes of the committed
behaviour policies (``behaviours/<env>/``), stored as Minari datasets and cut
into per-client partitions; their normalized score uses the references those
policies' manifests record.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from common.atomic import write_json
from common.config import ConfigError, ExperimentConfig
from common.data import TransitionDataset, load_npz, save_npz


class BehaviourPolicy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, observation: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class Task:
    name: str
    env_id: str
    levels: tuple[str, ...]
    make_behaviour: Callable[[str, np.random.Generator], BehaviourPolicy]
    expert_level: str  # normalized score 100
    random_level: str  # normalized score 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reference_episodes: int = 50
    mujoco: bool = False  # data from common.mujoco_data: committed policies, Minari datasets, whole episodes

    @property
    def policy_levels(self) -> tuple[str, ...]:
        """Levels that are a policy one can run (medium-replay is a replay buffer)."""
        return tuple(level for level in self.levels if level != "medium-replay")

    def make_env(self) -> gym.Env:
        return gym.make(self.env_id, **self.env_kwargs)


def _pendulum_behaviour(level: str, rng: np.random.Generator) -> BehaviourPolicy:
    from common.pendulum import PendulumBehaviour

    return PendulumBehaviour(level, rng)


def _turtlebot_behaviour(level: str, rng: np.random.Generator) -> BehaviourPolicy:
    from common.turtlebot_behaviours import make_behaviour

    return make_behaviour(level, rng)


class _CommittedPolicy:
    """A committed MuJoCo behaviour policy (``behaviours/<env>/<level>.pt``) acting on one observation."""

    def __init__(self, env_id: str, level: str, rng: np.random.Generator) -> None:
        from common.mujoco_data import load_behaviour_policy

        self._act = load_behaviour_policy(env_id, level, seed=int(rng.integers(2**31)))

    def reset(self) -> None:
        pass

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self._act(np.asarray(observation, dtype=np.float32)[None])[0]


def _mujoco_task(name: str, env_id: str) -> Task:
    return Task(name, env_id, ("expert", "medium", "medium-replay", "random"),
                lambda level, rng: _CommittedPolicy(env_id, level, rng),
                expert_level="expert", random_level="random", mujoco=True)


TASKS: dict[str, Task] = {
    "pendulum": Task("pendulum", "Pendulum-v1", ("expert", "degraded", "random"), _pendulum_behaviour,
                     expert_level="expert", random_level="random"),
    "turtlebot": Task("turtlebot", "fedora/TurtleBotNav-v0", ("collides", "fixed-avoid", "partial-avoid", "expert"),
                      _turtlebot_behaviour, expert_level="expert", random_level="collides"),
    "hopper": _mujoco_task("hopper", "Hopper-v5"),
    "halfcheetah": _mujoco_task("halfcheetah", "HalfCheetah-v5"),
    "walker2d": _mujoco_task("walker2d", "Walker2d-v5"),
}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ConfigError(f"config field 'task' = {name!r}; expected one of {', '.join(TASKS)}")
    task = TASKS[name]
    if task.env_id.startswith("fedora/"):
        import common.turtlebot  # noqa: F401  registers fedora/TurtleBotNav-v0 with gymnasium
    return task


def _stable_seed(*parts: Any) -> int:
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")


def collect_transitions(task: Task, level: str, size: int, seed: int) -> TransitionDataset:
    """Roll the level's behaviour policy until ``size`` transitions; a cut episode ends in a timeout."""
    env = task.make_env()
    rng = np.random.default_rng(seed)
    policy = task.make_behaviour(level, rng)
    columns: dict[str, list[Any]] = {k: [] for k in ("observations", "actions", "rewards", "next_observations",
                                                      "terminals", "timeouts")}
    episode = 0
    while len(columns["rewards"]) < size:
        observation, _ = env.reset(seed=seed + episode)
        policy.reset()
        episode += 1
        finished = False
        while not finished and len(columns["rewards"]) < size:
            action = np.asarray(policy(observation), dtype=np.float32)
            next_observation, reward, terminated, truncated, _ = env.step(action)
            cut = len(columns["rewards"]) + 1 == size
            for key, value in (("observations", observation), ("actions", action), ("rewards", reward),
                               ("next_observations", next_observation), ("terminals", float(terminated)),
                               ("timeouts", float((truncated or cut) and not terminated))):
                columns[key].append(value)
            observation, finished = next_observation, terminated or truncated
    env.close()
    return TransitionDataset(**{k: np.asarray(v, dtype=np.float32) for k, v in columns.items()})


def default_data_dir(config: ExperimentConfig) -> Path:
    if config.data_dir:
        return Path(config.data_dir).expanduser()
    return Path(os.environ.get("FEDORA_DATA_DIR", "~/.cache/fedora/datasets")).expanduser()


def partition_dir(config: ExperimentConfig) -> Path:
    """Where this config's client datasets live: built on first use unless ``partition_dir`` is set."""
    if config.partition_dir:
        return Path(config.partition_dir).expanduser()
    mix = "-".join(f"{level}{count}" for level, count in config.client_mix.items())
    return default_data_dir(config) / config.task / f"{mix}-n{config.transitions_per_client}-seed{config.seed}"


def client_levels(config: ExperimentConfig) -> list[str]:
    return [level for level, count in config.client_mix.items() for _ in range(count)]


def client_dataset_path(directory: Path, client_index: int) -> Path:
    return directory / f"client_{client_index:03d}.npz"


def ensure_client_datasets(config: ExperimentConfig, progress: Callable[[str], None] = print) -> Path:
    """Build the partition once (atomically: a half-built directory never looks finished)."""
    directory = partition_dir(config)
    if (directory / "manifest.json").is_file():
        return directory
    if config.partition_dir:
        raise ConfigError(f"{directory}: field 'partition_dir' points to a directory without manifest.json")
    task = get_task(config.task)
    unknown = sorted(set(config.client_mix) - set(task.levels))
    if unknown:
        raise ConfigError(f"config field 'client_mix' names unknown level(s) {', '.join(unknown)} for task "
                          f"{task.name!r}; valid levels: {', '.join(task.levels)}")
    if task.mujoco:
        from common.mujoco_data import build_partition

        progress(f"building the {task.env_id} partition {dict(config.client_mix)}, {config.transitions_per_client} "
                 "transitions per client (whole episodes; level datasets in $MINARI_DATASETS_PATH)")
        return build_partition(task.env_id, dict(config.client_mix), config.transitions_per_client, directory,
                               seed=config.seed)
    directory.parent.mkdir(parents=True, exist_ok=True)
    building = Path(tempfile.mkdtemp(dir=directory.parent, prefix=f".{directory.name}."))
    try:
        levels = client_levels(config)
        for index, level in enumerate(levels):
            progress(f"building dataset of client {index + 1}/{len(levels)} ({config.transitions_per_client} "
                     f"transitions)")
            dataset = collect_transitions(task, level, config.transitions_per_client,
                                          _stable_seed(config.seed, task.name, level, index))
            save_npz(dataset, client_dataset_path(building, index))
        write_json(building / "manifest.json", {
            "task": task.name, "env_id": task.env_id, "seed": config.seed,
            "clients": [{"index": i, "file": client_dataset_path(building, i).name, "level": level}
                        for i, level in enumerate(levels)],
        })
        os.replace(building, directory)
    except BaseException:
        shutil.rmtree(building, ignore_errors=True)
        raise
    return directory


def load_manifest(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "manifest.json").read_text())


def load_client_dataset(directory: Path, client_index: int) -> TransitionDataset:
    return load_npz(client_dataset_path(directory, client_index))


def reference_returns(config: ExperimentConfig) -> tuple[float, float]:
    """(random, expert) behaviour returns for the normalized score, measured once and cached (MuJoCo tasks:
    the committed policies' manifests)."""
    task = get_task(config.task)
    if task.mujoco:
        from common.mujoco_data import reference_returns as committed_references

        return committed_references(task.env_id)
    path = default_data_dir(config) / task.name / "reference_returns.json"
    if path.is_file():
        cached = json.loads(path.read_text())
        return float(cached["random"]), float(cached["expert"])
    from common.evaluation import evaluate_behaviour

    random_return = evaluate_behaviour(task, task.random_level, task.reference_episodes, seed=10_000)["mean_return"]
    expert_return = evaluate_behaviour(task, task.expert_level, task.reference_episodes, seed=10_000)["mean_return"]
    write_json(path, {"random": random_return, "expert": expert_return, "episodes": task.reference_episodes,
                      "random_level": task.random_level, "expert_level": task.expert_level})
    return random_return, expert_return


def normalized_score(episode_return: float, references: tuple[float, float]) -> float:
    random_return, expert_return = references
    return 100.0 * (episode_return - random_return) / (expert_return - random_return)


def model_spec(task: Task, config: ExperimentConfig) -> "ModelSpec":
    """Network shapes from the environment's spaces; the action space must be a symmetric box."""
    from common.fedora import ModelSpec

    env = task.make_env()
    low, high = env.action_space.low, env.action_space.high
    env.close()
    if not np.allclose(low, -high) or not np.allclose(high, high.flat[0]):
        raise ConfigError(f"task {task.name!r}: action space [{low}, {high}] is not a symmetric box with one bound")
    return ModelSpec(int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape)),
                     float(high.flat[0]), tuple(config.hidden_sizes))
