"""CQL and IQL on the pooled data of every client (the paper's appendix, Fig. 14), through d3rlpy.

The paper took these from CORL; here they come from d3rlpy, a maintained library, with its defaults for
each algorithm (CQL: conservative weight 5, 10 sampled actions; IQL: expectile 0.7, temperature 3) and the
config's network widths, learning rates, batch size, discount and tau. Like the other offline baselines
they train ``offline_steps_per_round`` steps a round and the run directory ends as theirs does (no
``policy.npz``: d3rlpy's actors are not this project's network). Installed apart, without d3rlpy's own
pins: see ``d3rlpy-requirements.txt``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import d3rlpy
import numpy as np
import torch

from common.data.partitions import client_dataset_path
from common.data.transitions import TransitionDataset, load_npz
from common.runs.config import ExperimentConfig, offline_steps_per_round
from common.runs.datasets import behaviour_returns, reference_returns
from common.runs.recorder import RunRecorder
from common.runs.rundir import client_levels_by_name
from common.seeds import evaluation_seed
from common.tasks import get_task
from common.tasks.base import rollout


def make_algorithm(config: ExperimentConfig) -> Any:
    encoder = d3rlpy.models.encoders.VectorEncoderFactory(hidden_units=list(config.hidden_sizes))
    shared = dict(
        batch_size=config.batch_size,
        gamma=config.discount,
        tau=config.tau,
        actor_learning_rate=config.actor_lr,
        critic_learning_rate=config.critic_lr,
        actor_encoder_factory=encoder,
        critic_encoder_factory=encoder,
    )
    if config.algorithm == "cql":
        return d3rlpy.algos.CQLConfig(**shared)
    return d3rlpy.algos.IQLConfig(**shared, value_encoder_factory=encoder)


def mdp_dataset(data: TransitionDataset) -> Any:
    timeouts = data.timeouts.copy()
    timeouts[-1] = max(timeouts[-1], 1.0 - data.terminals[-1])  # d3rlpy needs the last episode closed
    return d3rlpy.dataset.MDPDataset(data.observations, data.actions, data.rewards, data.terminals, timeouts)


def run_d3rlpy_baseline(
    config: ExperimentConfig, run_dir: Path, partition: Path, progress: Callable[[str], None] = print
) -> dict[str, Any]:
    torch.set_num_threads(config.torch_threads)
    logging.getLogger("d3rlpy").setLevel(logging.WARNING)
    d3rlpy.seed(config.seed)
    task = get_task(config.task)
    pooled = TransitionDataset.concatenate(
        [load_npz(client_dataset_path(partition, i)) for i in range(config.num_clients)]
    )
    dataset = mdp_dataset(pooled)
    algorithm = make_algorithm(config).create(device="cuda:0" if config.device == "cuda" else "cpu:0")
    algorithm.build_with_dataset(dataset)
    steps = offline_steps_per_round(config)
    recorder = RunRecorder(
        run_dir,
        config,
        reference_returns(config),
        client_levels_by_name(config),
        reports_success=task.reports_success,
        behaviour_returns=behaviour_returns(config),
    )
    evaluation = None
    for server_round in range(1, config.rounds + 1):
        started = time.monotonic()
        algorithm.fit(
            dataset,
            n_steps=steps,
            n_steps_per_epoch=steps,
            show_progress=False,
            save_interval=10**9,
            logger_adapter=d3rlpy.logging.NoopAdapterFactory(),
        )
        is_last = server_round == config.rounds
        evaluation = None
        if server_round % config.eval_every == 0 or is_last:
            episodes = config.final_eval_episodes if is_last else config.eval_episodes
            evaluation = rollout(
                task,
                lambda observations, _: algorithm.predict(np.asarray(observations, dtype=np.float32)),
                episodes,
                evaluation_seed(config.seed, server_round),
            )
        progress(recorder.record_round(server_round, None, evaluation, time.monotonic() - started))
    assert evaluation is not None  # the last round always evaluates
    return recorder.finish(
        evaluation,
        config.rounds,
        {"policies_evaluated": 1, "steps_per_round": steps, "library": f"d3rlpy {d3rlpy.__version__}"},
    )
