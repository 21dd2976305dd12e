"""The baselines that do not federate: TD3-BC on the pooled data (``centralized``; ``td3bc-rb`` with
return-weighted batches) and each client alone (``individual``, reported per behaviour level too).

They use the same learner as a federated client and, unless ``offline_steps`` gives them a budget of
their own (the paper's centralized runs: 5e5 steps), a client's step budget per round
(K = local_epochs * floor(|D_i| / batch)), so their curves line up with the federated ones round by
round. They run in-process: there is nothing to send.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.device import training_device
from common.algorithm.learner import LocalLearner, ModelSpec
from common.algorithm.networks import Actor
from common.algorithm.rebalancing import return_weighted_probabilities
from common.data.normalization import ObservationMoments, StateNormalization
from common.data.normalization import pooled as pooled_moments
from common.data.partitions import client_dataset_path, client_name
from common.data.transitions import TransitionDataset, load_npz
from common.runs.config import BATCHED_BASELINES, ExperimentConfig, objective, offline_steps_per_round
from common.runs.datasets import behaviour_returns, reference_returns
from common.runs.evaluation import as_policy, evaluate_actor
from common.runs.offline import load_client_datasets, run_task
from common.runs.recorder import RunRecorder, export_policy
from common.runs.rundir import client_levels_by_name
from common.seeds import client_seed, evaluation_seed
from common.tasks.base import EpisodeStats


def run_offline_baseline(
    config: ExperimentConfig, run_dir: Path, partition: Path, progress: Callable[[str], None] = print
) -> dict[str, Any]:
    torch.set_num_threads(config.torch_threads)
    task = run_task(config)
    spec = task.model_spec(config.hidden_sizes)
    clients = clients_datasets(config, partition)
    datasets = list(clients.values())
    pooled = config.algorithm != "individual"
    normalization = pooled_normalization(config, datasets)
    named = {"pooled": TransitionDataset.concatenate(datasets)} if pooled else clients
    if normalization is not None:
        named = {name: normalization.dataset(data) for name, data in named.items()}
    learners = OfflineLearners(config, spec, named)
    # the user's own files: a client of their mean size; a built-in task: its transitions_per_client, as before
    own_size = round(float(np.mean([len(d) for d in datasets]))) if config.client_datasets else None
    steps = offline_steps_per_round(config, own_size)
    levels = client_levels_by_name(config)
    recorder = RunRecorder(
        run_dir,
        config,
        reference_returns(config),
        levels,
        reports_success=task.reports_success,
        behaviour_returns=behaviour_returns(config),
    )
    by_level: dict[str, float] = {}
    for server_round in range(1, config.rounds + 1):
        started = time.monotonic()
        learners.train(steps)
        is_last = server_round == config.rounds
        evaluation = None
        if task.evaluates_online and (server_round % config.eval_every == 0 or is_last):
            episodes = config.final_eval_episodes if is_last else config.eval_episodes
            evaluations = {
                name: evaluate_actor(task, actor, episodes, evaluation_seed(config.seed, server_round), normalization)
                for name, actor in learners.actors().items()
            }
            evaluation = mean_evaluation(list(evaluations.values()))
            by_level = {} if pooled else level_scores(evaluations, levels, recorder.normalized)
        progress(
            recorder.record_round(
                server_round,
                None,
                evaluation,
                time.monotonic() - started,
                {f"normalized_score/{level}": score for level, score in by_level.items()}
                if evaluation is not None
                else None,
            )
        )
    export_policy(run_dir, learners.best_actor(), normalization)
    task.plot_policies(
        run_dir / "trajectories.png",
        {
            f"learned: {config.algorithm}" + (f" ({name})" if len(named) > 1 else ""): as_policy(actor, normalization)
            for name, actor in list(learners.actors().items())[:4]
        },
    )
    assert evaluation is not None or not task.evaluates_online  # the last round evaluates where it can
    extra: dict[str, Any] = {"policies_evaluated": len(named), "steps_per_round": steps}
    if by_level:
        extra["final_normalized_score_by_level"] = by_level
    return recorder.finish(evaluation, config.rounds, extra)


class OfflineLearners:
    """The baselines' policies by name (``pooled``, or each client's), trained by one :class:`BatchedLearner`
    on engine batched (fp32 or bf16: the batched update is the single learner's, to float rounding), else by a
    :class:`LocalLearner` each; td3bc-rb always by the latter, the one that draws return-weighted batches."""

    def __init__(self, config: ExperimentConfig, spec: ModelSpec, named: dict[str, TransitionDataset]) -> None:
        device = training_device(config.device)
        self.spec, self.names = spec, list(named)
        seeds = [client_seed(config.seed, name) for name in named]
        self.batched: BatchedLearner | None = None
        self.single: list[LocalLearner] = []
        if config.engine == "batched" and config.algorithm in BATCHED_BASELINES:
            self.batched = BatchedLearner(
                spec,
                objective(config),
                list(named.values()),
                config.actor_lr,
                config.critic_lr,
                device,
                seeds,
                precision=config.precision,
            )
            return
        self.single = [
            LocalLearner(
                spec,
                objective(config),
                data,
                config.actor_lr,
                config.critic_lr,
                device,
                seed=seed,
                sampling_probabilities=sampling_probabilities(config, data),
            )
            for data, seed in zip(named.values(), seeds)
        ]

    def train(self, steps: int) -> None:
        if self.batched is not None:
            self.batched.train([steps] * len(self.names))
        for learner in self.single:
            learner.train(steps)

    def actors(self) -> dict[str, Actor]:
        if self.batched is None:
            return {name: learner.actor for name, learner in zip(self.names, self.single)}
        actors = {}
        for index, name in enumerate(self.names):
            actor = self.spec.actor().to(self.batched.device)
            actor.load_state_dict(self.batched.state_dict(index)["actor"])
            actors[name] = actor.requires_grad_(False)
        return actors

    def best_actor(self) -> Actor:
        """The policy whose own critic values it highest (J on its own data): the one a run exports."""
        if self.batched is None:
            values = [learner.policy_value(learner.actor, learner.critic) for learner in self.single]
        else:
            values = self.batched.policy_values(self.batched.actor, self.batched.critic)
        return list(self.actors().values())[int(np.argmax(values))]


def clients_datasets(config: ExperimentConfig, partition: Path) -> dict[str, TransitionDataset]:
    """Each client's data by name: task offline's own files, else the built-in task's partition."""
    if config.client_datasets:
        return load_client_datasets(config)
    return {client_name(i): load_npz(client_dataset_path(partition, i)) for i in range(config.num_clients)}


def pooled_normalization(config: ExperimentConfig, datasets: list[TransitionDataset]) -> StateNormalization | None:
    """``state_normalization: federated`` on the pooled data: the mean and std pooled from each client's
    moments, as a federation's server forms them; on the pooled dataset that is TD3-BC's own normalization."""
    if config.state_normalization == "none":
        return None
    return pooled_moments([ObservationMoments.of(dataset) for dataset in datasets])


def sampling_probabilities(config: ExperimentConfig, dataset: TransitionDataset) -> np.ndarray | None:
    """td3bc-rb draws its batches return-weighted; every other baseline uniformly."""
    if config.algorithm != "td3bc-rb":
        return None
    return return_weighted_probabilities(dataset, config.rebalance_temperature)


def level_scores(
    evaluations: dict[str, EpisodeStats], levels: dict[str, str], normalized: Callable[[float], float]
) -> dict[str, float]:
    """The individual baseline per behaviour level: the mean normalized score of that level's clients."""
    grouped: dict[str, list[float]] = {}
    for name, stats in evaluations.items():
        grouped.setdefault(levels.get(name, "clients"), []).append(normalized(stats.mean_return))
    return {level: float(np.mean(scores)) for level, scores in grouped.items()}


def mean_evaluation(evaluations: list[EpisodeStats]) -> EpisodeStats:
    """The average over clients (individual) or the single pooled policy (centralized)."""
    return EpisodeStats(
        *(
            float(np.mean([getattr(e, f) for e in evaluations]))
            for f in ("mean_return", "std_return", "success_rate", "collision_rate")
        )
    )
