"""The Task interface: an environment, its behaviour policies, how clients' datasets are made, reference returns.

Every task (TurtleBot, Pendulum, the MuJoCo tasks) is a :class:`Task`; the runs layer asks the
task, and never branches on its name. A task's built-in datasets are collected once (seeded) into
a cache directory and reused: client k of level L always gets the same transitions for the same
seed. The level of each client is written only to the partition's ``manifest.json`` (for
reporting); the client sees just its ``.npz`` file.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from common.algorithm.learner import ModelSpec
from common.data.partitions import write_partition
from common.data.provenance import describe_difference, files_sha256, simulator_versions
from common.data.transitions import TransitionDataset
from common.files import write_json
from common.seeds import stable_seed

# (observations of the still-running episodes, their episode indices) -> actions
BatchPolicy = Callable[[np.ndarray, list[int]], np.ndarray]
# one observation -> one action (behaviour policies, exported policies, plots)
Policy = Callable[[np.ndarray], np.ndarray]
REFERENCE_SEED = 10_000  # episodes that measure the reference returns
# One colour per behaviour level in every figure of the project (clients' weights, trajectories, reports).
LEVEL_COLOURS = {
    "expert": "tab:green",
    "medium": "tab:orange",
    "medium-replay": "tab:purple",
    "random": "tab:gray",
    "degraded": "tab:orange",
    "collides": "tab:red",
    "fixed-avoid": "tab:orange",
    "partial-avoid": "tab:purple",
}
# ... and one per algorithm (none shared with a level).
ALGORITHM_COLOURS = {
    "fedora": "tab:blue",
    "fedora-paper": "navy",
    "fedora-ravg": "slateblue",
    "fedora-rc": "deepskyblue",
    "fed-a": "tab:brown",
    "fed-ac": "tab:pink",
    "fed-ac-prox": "tab:olive",
    "hdafl": "tab:cyan",
    "centralized": "black",
    "td3bc-rb": "dimgray",
    "individual": "gold",
}


class TaskError(ValueError):
    """A task, level or client mix that does not exist; the message names the field and the valid values."""


class BehaviourPolicy(Protocol):
    def reset(self) -> None: ...

    def __call__(self, observation: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class EpisodeStats:
    """What evaluating a policy for some episodes measured."""

    mean_return: float
    std_return: float
    success_rate: float
    collision_rate: float


@dataclass(frozen=True)
class Task:
    """A task with scripted or committed behaviour policies; subclasses override what differs."""

    name: str
    env_id: str
    levels: tuple[str, ...]
    expert_level: str  # normalized score 100
    random_level: str  # normalized score 0
    reports_success: bool = False  # episodes end in success or collision (TurtleBot): rates are worth printing
    reference_episodes: int = 50

    @property
    def evaluates_online(self) -> bool:
        """Whether the federated policy can be run in an environment (``task: offline`` without eval_env cannot)."""
        return True

    @property
    def policy_levels(self) -> tuple[str, ...]:
        """Levels that are a policy one can run (medium-replay is a replay buffer)."""
        return tuple(level for level in self.levels if level != "medium-replay")

    def make_env(self) -> gym.Env:
        return gym.make(self.env_id)

    def make_behaviour(self, level: str, rng: np.random.Generator) -> BehaviourPolicy:
        raise NotImplementedError

    def check_levels(self, levels: Mapping[str, int] | list[str], field: str = "client_mix") -> None:
        unknown = sorted(set(levels) - set(self.levels))
        if unknown:
            raise TaskError(
                f"config field '{field}' names unknown level(s) {', '.join(unknown)} for task "
                f"{self.name!r}; valid levels: {', '.join(self.levels)}"
            )

    def model_spec(self, hidden_sizes: tuple[int, ...]) -> ModelSpec:
        """Network shapes from the environment's spaces; the action space must be a symmetric box."""
        env = self.make_env()
        space = env.action_space
        env.close()
        if not isinstance(space, gym.spaces.Box):
            raise TaskError(f"task {self.name!r}: action space {space} is not a box (continuous actions)")
        low, high = space.low, space.high
        obs_dim, action_dim = int(np.prod(env.observation_space.shape or ())), int(np.prod(space.shape))
        if not np.allclose(low, -high) or not np.allclose(high, high.flat[0]):
            raise TaskError(f"task {self.name!r}: action space [{low}, {high}] is not a symmetric box with one bound")
        return ModelSpec(obs_dim, action_dim, float(high.flat[0]), tuple(hidden_sizes))

    def data_provenance(self) -> dict:
        """What the task's behaviour data depend on: its environment and behaviour code (this module, and its
        package's when it is one, with :mod:`common.tasks.base`) and the simulator versions."""
        source = sys.modules[type(self).__module__].__file__
        if source is None:  # defined interactively: no code to fingerprint
            raise TaskError(f"task {self.name!r}: its module {type(self).__module__} has no source file")
        module = Path(source)
        files = sorted(module.parent.glob("*.py")) if module.name == "__init__.py" else [module]
        return {
            "task": self.name,
            "env_id": self.env_id,
            "code": files_sha256([Path(__file__), *files]),
            "versions": simulator_versions(),
        }

    def partition_provenance(self, client_mix: Mapping[str, int], transitions_per_client: int, seed: int) -> dict:
        """The key of the partition :meth:`build_partition` writes for these arguments."""
        return {
            **self.data_provenance(),
            "client_mix": dict(client_mix),
            "transitions_per_client": int(transitions_per_client),
            "seed": int(seed),
        }

    def build_partition(
        self,
        client_mix: Mapping[str, int],
        transitions_per_client: int,
        directory: Path,
        seed: int,
        progress: Callable[[str], None],
        replace: bool = False,
    ) -> Path:
        """Roll each client's behaviour policy for its own seeded transitions; write the partition atomically
        (``replace``: over an existing one) with its key."""
        self.check_levels(client_mix)
        levels = [level for level, count in client_mix.items() for _ in range(count)]
        clients = []
        for index, level in enumerate(levels):
            progress(f"building dataset of client {index + 1}/{len(levels)} ({transitions_per_client} transitions)")
            clients.append(
                collect_transitions(self, level, transitions_per_client, stable_seed(seed, self.name, level, index))
            )
        provenance = self.partition_provenance(client_mix, transitions_per_client, seed)
        return write_partition(
            clients,
            levels,
            directory,
            {"task": self.name, "env_id": self.env_id, "seed": seed, "provenance": provenance},
            replace=replace,
        )

    def reference_returns(self, cache_dir: Path) -> tuple[float, float]:
        """(random, expert) behaviour returns for the normalized score, measured once and cached in ``cache_dir``
        with their key: a cache measured with other behaviour code or simulator versions is measured again."""
        path = cache_dir / self.name / "reference_returns.json"
        provenance = {
            **self.data_provenance(),
            "episodes": self.reference_episodes,
            "seed": REFERENCE_SEED,
            "levels": [self.random_level, self.expert_level],
        }
        cached = json.loads(path.read_text()) if path.is_file() else None
        if cached is not None and describe_difference(cached.get("provenance"), provenance) is None:
            return float(cached["random"]), float(cached["expert"])
        random_return = evaluate_behaviour(self, self.random_level, self.reference_episodes, REFERENCE_SEED)
        expert_return = evaluate_behaviour(self, self.expert_level, self.reference_episodes, REFERENCE_SEED)
        write_json(
            path,
            {
                "random": random_return.mean_return,
                "expert": expert_return.mean_return,
                "episodes": self.reference_episodes,
                "random_level": self.random_level,
                "expert_level": self.expert_level,
                "provenance": provenance,
            },
        )
        return random_return.mean_return, expert_return.mean_return

    def behaviour_returns(self, cache_dir: Path, levels: Iterable[str]) -> dict[str, float]:
        """The return of each behaviour policy ``levels`` names, for a report to state beside the references:
        random's and expert's are :meth:`reference_returns`'; another policy level is measured as they are
        (same episodes and seed) and cached with the same key; a level that is no policy is left out."""
        wanted = [level for level in dict.fromkeys(levels) if level in self.policy_levels]
        random_return, expert_return = self.reference_returns(cache_dir)
        returns = {self.random_level: random_return, self.expert_level: expert_return}
        others = [level for level in wanted if level not in returns]
        if others:
            returns.update(self._measured_returns(cache_dir, others))
        return {level: returns[level] for level in wanted}

    def _measured_returns(self, cache_dir: Path, levels: list[str]) -> dict[str, float]:
        path = cache_dir / self.name / "behaviour_returns.json"
        provenance = {**self.data_provenance(), "episodes": self.reference_episodes, "seed": REFERENCE_SEED}
        cached = json.loads(path.read_text()) if path.is_file() else None
        known: dict[str, float] = {}
        if cached is not None and describe_difference(cached.get("provenance"), provenance) is None:
            known = {str(level): float(value) for level, value in cached["returns"].items()}
        missing = [level for level in levels if level not in known]
        for level in missing:
            known[level] = evaluate_behaviour(self, level, self.reference_episodes, REFERENCE_SEED).mean_return
        if missing:
            write_json(path, {"returns": known, "episodes": self.reference_episodes, "provenance": provenance})
        return {level: known[level] for level in levels}

    def plot_policies(self, path: Path, policies: Mapping[str, Policy]) -> bool:
        """Draw the task's own figure of some policies to ``path`` (TurtleBot: the paper's trajectory plot);
        False when the task has none."""
        return False


def normalized_score(episode_return: Any, references: tuple[float, float]) -> Any:
    """100 x (R - R_random) / (R_expert - R_random): 0 is the random level, 100 the expert (D4RL's convention)."""
    random_return, expert_return = references
    score = 100.0 * (np.asarray(episode_return, dtype=np.float64) - random_return) / (expert_return - random_return)
    return float(score) if score.ndim == 0 else score


def rollout(task: Task, act: BatchPolicy, episodes: int, seed: int) -> EpisodeStats:
    """Mean and spread of :func:`episode_outcomes`."""
    returns, successes, collisions = episode_outcomes(task, act, episodes, seed)
    return EpisodeStats(float(returns.mean()), float(returns.std()), float(successes.mean()), float(collisions.mean()))


def episode_outcomes(task: Task, act: BatchPolicy, episodes: int, seed: int) -> tuple[np.ndarray, ...]:
    """Run ``episodes`` seeded episodes side by side (episode i resets with ``seed + i``), one batched policy
    call per step; returns each episode's return, success and collision flags."""
    envs = [task.make_env() for _ in range(episodes)]
    observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    returns, successes, collisions = np.zeros(episodes), np.zeros(episodes), np.zeros(episodes)
    active = list(range(episodes))
    while active:
        actions = act(np.stack([observations[i] for i in active]).astype(np.float32), active)
        still_active = []
        for i, action in zip(active, actions):
            observation, reward, terminated, truncated, info = envs[i].step(action)
            returns[i] += reward
            observations[i] = observation
            if terminated or truncated:
                successes[i] = float(info.get("is_success", False))
                collisions[i] = float(info.get("is_collision", False))
            else:
                still_active.append(i)
        active = still_active
    for env in envs:
        env.close()
    return returns, successes, collisions


def evaluate_behaviour(task: Task, level: str, episodes: int, seed: int) -> EpisodeStats:
    """A behaviour policy's own figures; one policy object per episode so stateful policies stay apart."""
    rng = np.random.default_rng(seed)
    policies = [task.make_behaviour(level, rng) for _ in range(episodes)]
    for policy in policies:
        policy.reset()

    def act(observations: np.ndarray, indices: list[int]) -> np.ndarray:
        return np.stack([np.asarray(policies[i](o), dtype=np.float32) for o, i in zip(observations, indices)])

    return rollout(task, act, episodes, seed)


def collect_transitions(task: Task, level: str, size: int, seed: int) -> TransitionDataset:
    """Roll the level's behaviour policy until ``size`` transitions; a cut episode ends in a timeout."""
    env = task.make_env()
    rng = np.random.default_rng(seed)
    policy = task.make_behaviour(level, rng)
    columns: dict[str, list[Any]] = {
        k: [] for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
    }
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
            for key, value in (
                ("observations", observation),
                ("actions", action),
                ("rewards", reward),
                ("next_observations", next_observation),
                ("terminals", float(terminated)),
                ("timeouts", float((truncated or cut) and not terminated)),
            ):
                columns[key].append(value)
            observation, finished = next_observation, terminated or truncated
    env.close()
    return TransitionDataset(**{k: np.asarray(v, dtype=np.float32) for k, v in columns.items()})
