"""``fedora bench``: local-update steps/s of the full FEDORA loss on Hopper-sized nets."""

from __future__ import annotations

import time

import numpy as np
import torch

from common.algorithm.learner import LocalLearner, ModelSpec, initial_vectors
from common.data.transitions import TransitionDataset
from common.runs.config import ExperimentConfig, objective, resolve


def synthetic_dataset(size: int, obs_dim: int, action_dim: int, seed: int = 0) -> TransitionDataset:
    rng = np.random.default_rng(seed)
    return TransitionDataset(
        observations=rng.normal(size=(size, obs_dim)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(size, action_dim)).astype(np.float32),
        rewards=rng.normal(size=size).astype(np.float32),
        next_observations=rng.normal(size=(size, obs_dim)).astype(np.float32),
        terminals=(rng.random(size) < 0.01).astype(np.float32),
        timeouts=np.zeros(size, dtype=np.float32),
    )


def benchmark_local_update(steps: int = 2000, obs_dim: int = 11, action_dim: int = 3, dataset_size: int = 5000,
                           device: str = "cpu", threads: int | None = None, warmup: int = 200) -> dict[str, float]:
    """Two FEDORA rounds (the second with pi_prev, so every loss term is on); times the second."""
    if threads is not None:
        torch.set_num_threads(threads)
    config = resolve(ExperimentConfig(algorithm="fedora"))
    spec = ModelSpec(obs_dim, action_dim, 1.0, config.hidden_sizes)
    learner = LocalLearner(spec, objective(config), synthetic_dataset(dataset_size, obs_dim, action_dim),
                           config.actor_lr, config.critic_lr, torch.device(device), seed=0)
    actor, critic = initial_vectors(spec, seed=0)
    learner.run_round(actor, critic, warmup)
    _synchronize(device)
    start = time.perf_counter()
    learner.run_round(actor, critic, steps)
    _synchronize(device)
    elapsed = time.perf_counter() - start
    return {"steps": steps, "seconds": elapsed, "steps_per_second": steps / elapsed, "device": device,
            "threads": torch.get_num_threads(), "batch_size": config.batch_size}


def _synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
