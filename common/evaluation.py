"""Online evaluation of a policy in the environment, for reporting only (nothing trains from it)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from common.tasks import Task

# (observations of the still-running episodes, their episode indices) -> actions
BatchPolicy = Callable[[np.ndarray, list[int]], np.ndarray]


def rollout(task: Task, act: BatchPolicy, episodes: int, seed: int) -> dict[str, float]:
    """Run ``episodes`` seeded episodes side by side, one batched policy call per step."""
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
    return {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
            "success_rate": float(successes.mean()), "collision_rate": float(collisions.mean())}


def evaluate_actor(task: Task, actor: torch.nn.Module, episodes: int, seed: int) -> dict[str, float]:
    device = next(actor.parameters()).device

    @torch.no_grad()
    def act(observations: np.ndarray, _: list[int]) -> np.ndarray:
        return actor(torch.as_tensor(observations, device=device)).cpu().numpy()

    return rollout(task, act, episodes, seed)


def evaluate_behaviour(task: Task, level: str, episodes: int, seed: int) -> dict[str, float]:
    """A behaviour policy's own figures; one policy object per episode so stateful policies stay apart."""
    rng = np.random.default_rng(seed)
    policies = [task.make_behaviour(level, rng) for _ in range(episodes)]
    for policy in policies:
        policy.reset()

    def act(observations: np.ndarray, indices: list[int]) -> np.ndarray:
        return np.stack([np.asarray(policies[i](o), dtype=np.float32) for o, i in zip(observations, indices)])

    return rollout(task, act, episodes, seed)
