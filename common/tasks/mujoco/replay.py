"""Replaying a behaviour training run from its actor snapshots: D4RL's medium-replay without a stored buffer.

A training run commits actor snapshots (``step<N>.pt``: the committed-actor payload plus ``log_std_head``, the
Gaussian actor's log-std layer). Rolling them out in order, each over the steps from its own to the next one's,
with the actor's own tanh-Gaussian exploration (uniform actions before ``learning_starts``, as the learner
had), gives a stand-in for the replay buffer the run filled: what its agent saw, policy by policy. It is not
the buffer itself: the learner changes every step, a snapshot stands for the 10k steps after it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from common.data.transitions import DatasetError
from common.tasks.actors import ExploringActor, action_bounds

# The replay buffer's fields (stable-baselines3's names): ``dones`` are terminations or truncations,
# ``timeouts`` the truncations among them.
BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def snapshot_schedule(actors_dir: str | Path, up_to_step: int) -> list[tuple[int, Path]]:
    """``(step, path)`` of the snapshots in ``actors_dir`` taken before ``up_to_step``, in step order."""
    snapshots = []
    for path in Path(actors_dir).glob("step*.pt"):
        try:
            step = int(path.stem[4:])
        except ValueError:
            continue  # not a snapshot
        if step < up_to_step:
            snapshots.append((step, path))
    return sorted(snapshots)


def load_snapshot(path: Path) -> ExploringActor:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # a truncated or foreign file: one clear error
        raise DatasetError(f"{path}: not a readable actor snapshot ({type(error).__name__}: {error})") from None
    return ExploringActor(payload, path)


def rollout_snapshots(
    env_id: str, schedule: list[tuple[int, Path]], steps: int, learning_starts: int, seed: int = 0
) -> dict[str, np.ndarray]:
    """``steps`` transitions in buffer layout (:data:`BUFFER_FIELDS`, one row per step) of one env run on
    without resets between policies: uniform actions before ``learning_starts``, then at step ``t`` the
    latest snapshot taken at or before ``t``. Deterministic in ``seed``."""
    if steps > learning_starts and not any(step <= learning_starts for step, _ in schedule):
        raise DatasetError(
            f"snapshots: none taken by step {learning_starts} (the first learned step); have {[s for s, _ in schedule]}"
        )
    env = gym.make(env_id)
    rng = np.random.default_rng(seed)
    low, high = action_bounds(env.action_space)
    rows: dict[str, list[Any]] = {name: [] for name in BUFFER_FIELDS}
    pending = list(schedule)
    actor: ExploringActor | None = None
    observation, _ = env.reset(seed=seed)
    for t in range(steps):
        while pending and pending[0][0] <= t:
            actor = load_snapshot(pending.pop(0)[1])
        if t < learning_starts:
            action = rng.uniform(low, high).astype(np.float32)
        else:  # the check above: a snapshot is loaded by learning_starts
            assert actor is not None
            action = actor(observation, rng.standard_normal(len(low))).astype(np.float32)
        next_observation, reward, terminated, truncated, _ = env.step(action)
        for name, value in zip(
            BUFFER_FIELDS,
            (observation, next_observation, action, reward, terminated or truncated, truncated and not terminated),
        ):
            rows[name].append(value)
        observation = env.reset()[0] if terminated or truncated else next_observation
    env.close()
    return {
        name: np.asarray(values, dtype=np.float32).reshape(steps, -1)
        if name in ("observations", "next_observations", "actions")
        else np.asarray(values, dtype=np.float32)
        for name, values in rows.items()
    }
