"""``fedora bench``: local-update steps/s of the full FEDORA loss on Hopper-sized nets, one or many clients."""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.device import (
    ThreadBudget,
    has_native_bf16,
    processor_name,
    retain_freed_memory,
    subnormals_flushed,
)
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


ENGINES = ("single", "batched")


def benchmark_local_update(
    steps: int = 2000,
    clients: int = 1,
    engine: str = "single",
    precision: str = "fp32",
    obs_dim: int = 11,
    action_dim: int = 3,
    dataset_size: int = 5000,
    device: str = "cpu",
    threads: int | None = None,
    warmup: int = 200,
) -> dict[str, float | int | str]:
    """Two FEDORA rounds of ``clients`` Hopper-sized clients (the second with pi_prev, so every loss term is on);
    times the second. ``single``: one LocalLearner per client, one after another (as a round's clients share a
    machine today); ``batched``: one BatchedLearner for all of them. ``threads`` None: the batched engine's
    choice, every core that other processes leave idle (:class:`ThreadBudget`)."""
    torch.set_num_threads(threads if threads is not None else ThreadBudget(os.cpu_count() or 1).threads())
    freed_memory_retained = retain_freed_memory()
    with subnormals_flushed() as denormals_flushed:  # what the learners' training does, reported
        pass
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}; expected one of {', '.join(ENGINES)}")
    if engine == "single" and precision != "fp32":
        raise ValueError("precision: the single learner runs fp32 only; bf16 needs --engine batched")
    config = resolve(ExperimentConfig(algorithm="fedora"))
    spec = ModelSpec(obs_dim, action_dim, 1.0, config.hidden_sizes)
    datasets = [synthetic_dataset(dataset_size, obs_dim, action_dim, seed=c) for c in range(clients)]
    target = torch.device(device)
    actor, critic = initial_vectors(spec, seed=0)
    if engine == "batched":
        learner = BatchedLearner(
            spec,
            objective(config),
            datasets,
            config.actor_lr,
            config.critic_lr,
            target,
            list(range(clients)),
            precision=precision,
        )

        def run(local_steps: int) -> None:
            learner.run_round(actor, critic, [local_steps] * clients)
    else:
        learners = [
            LocalLearner(spec, objective(config), d, config.actor_lr, config.critic_lr, target, seed=c)
            for c, d in enumerate(datasets)
        ]

        def run(local_steps: int) -> None:
            for single in learners:
                single.run_round(actor, critic, local_steps)

    run(warmup)
    _synchronize(device)
    start = time.perf_counter()
    run(steps)
    _synchronize(device)
    elapsed = time.perf_counter() - start
    return {
        "client_steps_per_s": clients * steps / elapsed,
        "steps_per_second": steps / elapsed,
        "clients": clients,
        "engine": engine,
        "precision": precision,
        "device": device,
        "threads": torch.get_num_threads(),
        "processor": processor_name(target),
        "native_bf16": has_native_bf16(target),
        "freed_memory_retained": freed_memory_retained,
        "denormals_flushed": denormals_flushed,
        "steps": steps,
        "seconds": elapsed,
        "batch_size": config.batch_size,
        "dataset_size": dataset_size,
        "obs_dim": obs_dim,
        "action_dim": action_dim,
    }


def _synchronize(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()
