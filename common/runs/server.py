"""The server's side of a round, free of Flower: check replies, weight them, average, evaluate, record.

One round ends in one place, :meth:`FederatedServer.complete_round`: aggregate, evaluate when
due, record, checkpoint and, after the last round, export the policy and write the summary.
``fedora_server.strategy.FedoraStrategy`` turns Flower messages into
:class:`~common.algorithm.report.ClientReport` objects and calls it.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from common.algorithm.aggregation import cap_weights, client_weights, clip_to_robust_band, weighted_average
from common.algorithm.learner import ModelSpec, initial_vectors
from common.algorithm.packing import check_vector, parameter_count, unpack_into
from common.algorithm.report import ClientReport, non_finite_metrics
from common.runs.config import ConfigError, ExperimentConfig
from common.runs.datasets import reference_returns
from common.runs.evaluation import as_policy, evaluate_actor
from common.runs.recorder import AggregatedRound, RunRecorder, export_policy, load_checkpoint, save_checkpoint
from common.runs.rundir import client_levels_by_name
from common.seeds import evaluation_seed
from common.tasks import get_task
from common.tasks.base import EpisodeStats, Task

log = logging.getLogger("fedora.server")


class FederatedServer:
    """Holds pi_fed and Q_fed and applies FEDORA's (or a baseline's) aggregation rule."""

    def __init__(self, config: ExperimentConfig, task: Task, spec: ModelSpec, recorder: RunRecorder,
                 actor_vector: np.ndarray, critic_vector: np.ndarray, completed_rounds: int = 0) -> None:
        self.config, self.task, self.spec, self.recorder = config, task, spec, recorder
        self.actor_vector, self.critic_vector = actor_vector, critic_vector
        self.completed_rounds = completed_rounds  # rounds already done before a resume
        self.fingerprints = (spec.actor_fingerprint(), spec.critic_fingerprint())
        self.actor_length = parameter_count(spec.actor())
        self.critic_length = parameter_count(spec.critic())
        self.evaluation_actor = spec.actor()

    @classmethod
    def start(cls, config: ExperimentConfig, run_dir: Path) -> FederatedServer:
        """pi_fed^1 and Q_fed^1 from the seed, or the last checkpoint of ``run_dir`` when it has one."""
        task = get_task(config.task)
        spec = task.model_spec(config.hidden_sizes)
        actor_vector, critic_vector = initial_vectors(spec, config.seed)
        completed = 0
        checkpoint = run_dir / "checkpoints" / "latest.pt"
        if checkpoint.is_file():
            completed, actor_vector, critic_vector, fingerprints = load_checkpoint(checkpoint)
            if fingerprints != (spec.actor_fingerprint(), spec.critic_fingerprint()):
                raise ConfigError(f"{checkpoint}: checkpoint is for model layout {fingerprints}, not this config's")
            log.info("resuming %s after round %d of %d", run_dir, completed, config.rounds)
        recorder = RunRecorder(run_dir, config, reference_returns(config), client_levels_by_name(config),
                               resume_after=completed, reports_success=task.reports_success)
        return cls(config, task, spec, recorder, actor_vector, critic_vector, completed)

    @property
    def remaining_rounds(self) -> int:
        return max(self.config.rounds - self.completed_rounds, 0)

    def rejection_reason(self, report: ClientReport) -> str | None:
        """Why a reply must not enter the average (garbage, wrong model, non-finite values), or None."""
        for label, vector, fingerprint, expected, length in (
            ("actor", report.update.actor_vector, report.actor_fingerprint, self.fingerprints[0], self.actor_length),
            ("critic", report.update.critic_vector, report.critic_fingerprint, self.fingerprints[1],
             self.critic_length),
        ):
            reason = check_vector(vector, length, fingerprint, expected)
            if reason is not None:
                return f"{label} vector {reason}"
        non_finite = non_finite_metrics(report.metrics)
        if non_finite:
            return f"metric(s) {', '.join(non_finite)} not finite"
        if report.dataset_size <= 0:
            return f"dataset size {report.dataset_size} is not positive"
        return None

    def aggregate(self, reports: list[ClientReport], failures: list[str]) -> AggregatedRound:
        """w_i from J_i and |D_i|; pi_fed = sum w_i pi_i, Q_fed = sum w_i Q_i. Too few usable replies: keep the model."""
        usable, dropped = [], list(failures)
        for report in reports:
            reason = self.rejection_reason(report)
            if reason is None:
                usable.append(report)
            else:
                log.warning("dropping the reply of %s from this round: %s", report.name, reason)
                dropped.append(report.name)
        if len(usable) < self.config.min_fit_clients:
            log.warning("only %d usable replies (min_fit_clients=%d): keeping the previous federated model",
                        len(usable), self.config.min_fit_clients)
            return AggregatedRound([], np.zeros(0), np.zeros(0), dropped)
        values = np.array([r.metrics.policy_value for r in usable])
        if self.config.value_guard:
            values = clip_to_robust_band(values, self.config.value_guard_band)
        sizes = [r.dataset_size for r in usable]
        actor_weights, critic_weights = (
            cap_weights(client_weights(values, sizes, temperature, self.config.weighting), self.config.max_client_weight)
            for temperature in (self.config.actor_temperature, self.config.critic_temperature))
        self.actor_vector = weighted_average([r.update.actor_vector for r in usable], actor_weights)
        if self.config.federate_critic:
            self.critic_vector = weighted_average([r.update.critic_vector for r in usable], critic_weights)
        return AggregatedRound(usable, actor_weights, critic_weights, dropped)

    def complete_round(self, server_round: int, reports: list[ClientReport], failures: list[str],
                       round_wall_s: float) -> str:
        """The end of round ``server_round`` (counted from the run's start), in order: aggregate, evaluate when
        due, record, checkpoint; after the last round, export the policy and write the summary. Returns the
        round's progress line."""
        aggregated = self.aggregate(reports, failures)
        is_last = server_round >= self.config.rounds
        evaluation = None
        if server_round % self.config.eval_every == 0 or is_last:
            episodes = self.config.final_eval_episodes if is_last else self.config.eval_episodes
            evaluation = self.evaluate(episodes, evaluation_seed(self.config.seed, server_round)) if episodes else None
        line = self.recorder.record_round(server_round, aggregated, evaluation, round_wall_s)
        save_checkpoint(self.recorder.run_dir, server_round, self.actor_vector, self.critic_vector, self.fingerprints)
        self.completed_rounds = server_round
        if is_last and evaluation is not None:
            self.export_final_policy()
            summary = self.recorder.finish(evaluation, server_round)
            line += (f"\nfinal: return {summary['final_return']:.2f}, normalized score "
                     f"{summary['final_normalized_score']:.1f} over {self.config.final_eval_episodes} episodes")
        return line

    def evaluate(self, episodes: int, seed: int) -> EpisodeStats:
        unpack_into(self.evaluation_actor, self.actor_vector)
        return evaluate_actor(self.task, self.evaluation_actor, episodes, seed)

    def export_final_policy(self) -> Path:
        unpack_into(self.evaluation_actor, self.actor_vector)
        path = export_policy(self.recorder.run_dir, self.evaluation_actor)
        self.task.plot_policies(self.recorder.run_dir / "trajectories.png",
                                {f"learned: {self.config.algorithm}": as_policy(self.evaluation_actor)})
        return path
