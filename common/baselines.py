"""The two baselines that do not federate: centralized TD3-BC on pooled data, and each client alone.

Both use the same learner and the same step budget per round as a federated
client (K = local_epochs * floor(|D_i| / batch)), so their curves line up with
the federated ones round by round. They run in-process: there is nothing to send.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.config import ExperimentConfig
from common.data import TransitionDataset
from common.evaluation import evaluate_actor
from common.federation import plot_task_figure
from common.fedora import LocalLearner, LocalObjective, local_steps_per_round
from common.reporting import RunRecorder, export_policy
from common.runs import client_levels_by_name, client_name
from common.tasks import get_task, load_client_dataset, model_spec, reference_returns
from common.torch_runtime import training_device


def run_offline_baseline(config: ExperimentConfig, run_dir: Path, partition: Path,
                         progress: Callable[[str], None] = print) -> dict[str, Any]:
    torch.set_num_threads(config.torch_threads)
    task = get_task(config.task)
    spec = model_spec(task, config)
    datasets = [load_client_dataset(partition, i) for i in range(config.num_clients)]
    if config.algorithm == "centralized":
        named = {"pooled": TransitionDataset.concatenate(datasets)}
    else:
        named = {client_name(i): d for i, d in enumerate(datasets)}
    device = training_device(config.device)
    objective = LocalObjective.from_config(config)
    learners = {name: LocalLearner(spec, objective, data, config.actor_lr, config.critic_lr, device,
                                   seed=config.seed * 1_000_003 + i) for i, (name, data) in enumerate(named.items())}
    steps = local_steps_per_round(config, config.transitions_per_client)
    recorder = RunRecorder(run_dir, config, reference_returns(config), client_levels_by_name(config))
    evaluation: dict[str, float] = {}
    for server_round in range(1, config.rounds + 1):
        started = time.monotonic()
        for learner in learners.values():
            learner.train(steps)
        is_last = server_round == config.rounds
        if server_round % config.eval_every == 0 or is_last:
            episodes = config.final_eval_episodes if is_last else config.eval_episodes
            evaluation = mean_evaluation([evaluate_actor(task, learner.actor, episodes, config.seed * 7919 + server_round)
                                          for learner in learners.values()])
        line = recorder.record_round(server_round, [], [], evaluation if evaluation else None,
                                     time.monotonic() - started)
        progress(line)
    best = max(learners.values(), key=lambda l: l.policy_value(l.actor, l.critic))
    export_policy(run_dir, best.actor)
    plot_task_figure(task, run_dir, {f"learned: {config.algorithm}" + (f" ({name})" if len(learners) > 1 else ""):
                                     learner.actor for name, learner in list(learners.items())[:4]})
    return recorder.finish(evaluation, config.rounds, {"policies_evaluated": len(learners)})


def mean_evaluation(evaluations: list[dict[str, float]]) -> dict[str, float]:
    """The average over clients (individual) or the single pooled policy (centralized)."""
    return {key: float(np.mean([e[key] for e in evaluations])) for key in evaluations[0]}
