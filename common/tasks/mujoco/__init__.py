"""The paper's MuJoCo tasks (gymnasium's v5 Hopper, HalfCheetah, Walker2d) with D4RL-style behaviour levels.

Client data are whole episodes of the committed behaviour policies (:mod:`.policies`), stored as
Minari level datasets and cut into partitions (:mod:`.levels`); the normalized score uses the
random and expert returns the committed manifests record.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.tasks.base import BehaviourPolicy, Task
from common.tasks.mujoco.levels import build_partition, partition_provenance
from common.tasks.mujoco.policies import (
    LEVELS,
    load_behaviour_manifest,
    load_behaviour_policy,
    reference_returns,
)


class CommittedPolicy:
    """A committed behaviour policy acting on one observation."""

    def __init__(self, env_id: str, level: str, rng: np.random.Generator) -> None:
        self._act = load_behaviour_policy(env_id, level, seed=int(rng.integers(2**31)))

    def reset(self) -> None:
        """Stateless; present for the behaviour-policy interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return self._act(np.asarray(observation, dtype=np.float32)[None])[0]


@dataclass(frozen=True)
class MujocoTask(Task):
    def make_behaviour(self, level: str, rng: np.random.Generator) -> BehaviourPolicy:
        return CommittedPolicy(self.env_id, level, rng)

    def partition_provenance(self, client_mix: Mapping[str, int], transitions_per_client: int, seed: int) -> dict:
        return partition_provenance(self.env_id, dict(client_mix), transitions_per_client, seed)

    def build_partition(
        self,
        client_mix: Mapping[str, int],
        transitions_per_client: int,
        directory: Path,
        seed: int,
        progress: Callable[[str], None],
        replace: bool = False,
    ) -> Path:
        """Always replaces: the partition is written staged, and built only when missing or stale."""
        self.check_levels(client_mix)
        progress(
            f"building the {self.env_id} partition {dict(client_mix)}, {transitions_per_client} transitions "
            "per client (whole episodes; level datasets in $MINARI_DATASETS_PATH)"
        )
        return build_partition(self.env_id, dict(client_mix), transitions_per_client, directory, seed=seed)

    def reference_returns(self, cache_dir: Path) -> tuple[float, float]:
        return reference_returns(self.env_id)

    def behaviour_returns(self, cache_dir: Path, levels: Iterable[str]) -> dict[str, float]:
        """Each level's return as its committed manifest records it (medium-replay's: its rollouts')."""
        return {
            level: float(load_behaviour_manifest(self.env_id, level)["return_mean"]) for level in dict.fromkeys(levels)
        }


def _mujoco_task(name: str, env_id: str) -> MujocoTask:
    return MujocoTask(name, env_id, LEVELS, expert_level="expert", random_level="random")


HOPPER = _mujoco_task("hopper", "Hopper-v5")
HALFCHEETAH = _mujoco_task("halfcheetah", "HalfCheetah-v5")
WALKER2D = _mujoco_task("walker2d", "Walker2d-v5")
