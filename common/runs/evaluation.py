"""Online evaluation of a policy in the environment, for reporting only (nothing trains from it)."""

from __future__ import annotations

import numpy as np
import torch

from common.tasks.base import EpisodeStats, Policy, Task, rollout


def evaluate_actor(task: Task, actor: torch.nn.Module, episodes: int, seed: int) -> EpisodeStats:
    device = next(actor.parameters()).device

    @torch.no_grad()
    def act(observations: np.ndarray, _: list[int]) -> np.ndarray:
        return actor(torch.as_tensor(observations, device=device)).cpu().numpy()

    return rollout(task, act, episodes, seed)


def as_policy(actor: torch.nn.Module) -> Policy:
    """One observation -> one action, for figures."""

    @torch.no_grad()
    def act(observation: np.ndarray) -> np.ndarray:
        return actor(torch.as_tensor(observation, dtype=torch.float32)[None])[0].numpy()

    return act
