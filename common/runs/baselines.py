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

from common.algorithm.device import training_device
from common.algorithm.learner import LocalLearner
from common.data.partitions import client_dataset_path, client_name
from common.data.transitions import TransitionDataset, load_npz
from common.runs.config import ExperimentConfig, local_steps, objective
from common.runs.datasets import reference_returns
from common.runs.evaluation import as_policy, evaluate_actor
from common.runs.recorder import RunRecorder, export_policy
from common.runs.rundir import client_levels_by_name
from common.seeds import client_seed, evaluation_seed
from common.tasks import get_task
from common.tasks.base import EpisodeStats


def run_offline_baseline(config: ExperimentConfig, run_dir: Path, partition: Path,
                         progress: Callable[[str], None] = print) -> dict[str, Any]:
    torch.set_num_threads(config.torch_threads)
    task = get_task(config.task)
    spec = task.model_spec(config.hidden_sizes)
    datasets = [load_npz(client_dataset_path(partition, i)) for i in range(config.num_clients)]
    if config.algorithm == "centralized":
        named = {"pooled": TransitionDataset.concatenate(datasets)}
    else:
        named = {client_name(i): d for i, d in enumerate(datasets)}
    device = training_device(config.device)
    learners = {name: LocalLearner(spec, objective(config), data, config.actor_lr, config.critic_lr, device,
                                   seed=client_seed(config.seed, name)) for name, data in named.items()}
    steps = local_steps(config, config.transitions_per_client)
    recorder = RunRecorder(run_dir, config, reference_returns(config), client_levels_by_name(config),
                           reports_success=task.reports_success)
    for server_round in range(1, config.rounds + 1):
        started = time.monotonic()
        for learner in learners.values():
            learner.train(steps)
        is_last = server_round == config.rounds
        evaluation = None
        if server_round % config.eval_every == 0 or is_last:
            episodes = config.final_eval_episodes if is_last else config.eval_episodes
            evaluation = mean_evaluation([evaluate_actor(task, learner.actor, episodes,
                                                         evaluation_seed(config.seed, server_round))
                                          for learner in learners.values()])
        progress(recorder.record_round(server_round, None, evaluation, time.monotonic() - started))
    best = max(learners.values(), key=lambda l: l.policy_value(l.actor, l.critic))
    export_policy(run_dir, best.actor)
    task.plot_policies(run_dir / "trajectories.png",
                       {f"learned: {config.algorithm}" + (f" ({name})" if len(learners) > 1 else ""):
                        as_policy(learner.actor) for name, learner in list(learners.items())[:4]})
    assert evaluation is not None  # the last round always evaluates
    return recorder.finish(evaluation, config.rounds, {"policies_evaluated": len(learners)})


def mean_evaluation(evaluations: list[EpisodeStats]) -> EpisodeStats:
    """The average over clients (individual) or the single pooled policy (centralized)."""
    return EpisodeStats(*(float(np.mean([getattr(e, f) for e in evaluations]))
                          for f in ("mean_return", "std_return", "success_rate", "collision_rate")))
