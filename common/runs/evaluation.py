"""Online evaluation of a policy in the environment, for reporting only (nothing trains from it)."""

from __future__ import annotations

import numpy as np
import torch

from common.algorithm.device import torch_threads
from common.data.normalization import StateNormalization
from common.tasks.base import EpisodeStats, Policy, Task, rollout


def evaluate_actor(
    task: Task, actor: torch.nn.Module, episodes: int, seed: int, normalization: StateNormalization | None = None
) -> EpisodeStats:
    """The actor's episodes from the environment's raw observations (normalized first when the run trains on
    normalized states), on one CPU thread: a matmul's rounding depends on how many threads share it, and an
    episode turns a 1e-7 change in an action into another return (the same Hopper policy and seed returned
    2293.17 at 1 thread and 2292.94 at 2), so the return depends only on the policy and the seed, not on the
    threads the load left the run (docs/performance.md, "Threads")."""
    device = next(actor.parameters()).device

    @torch.no_grad()
    def act(observations: np.ndarray, _: list[int]) -> np.ndarray:
        return actor(torch.as_tensor(_inputs(observations, normalization), device=device)).cpu().numpy()

    with torch_threads(1):
        return rollout(task, act, episodes, seed)


def as_policy(actor: torch.nn.Module, normalization: StateNormalization | None = None) -> Policy:
    """One raw observation -> one action, for figures."""

    @torch.no_grad()
    def act(observation: np.ndarray) -> np.ndarray:
        inputs = torch.as_tensor(_inputs(observation, normalization), dtype=torch.float32)
        return actor(inputs[None])[0].numpy()

    return act


def _inputs(observations: np.ndarray, normalization: StateNormalization | None) -> np.ndarray:
    return observations if normalization is None else normalization.apply(observations)
