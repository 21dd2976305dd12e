"""The server's side of a round, free of Flower: check replies, weight them, average, evaluate, record.

One round ends in one place, :meth:`FederatedServer.complete_round`: aggregate, evaluate when
due, record, checkpoint and, after the last round, export the policy and write the summary.
``fedora_server.strategy.FedoraStrategy`` turns Flower messages into
:class:`~common.algorithm.report.ClientReport` objects and calls it.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.algorithm.aggregation import (
    cap_weights,
    client_weights,
    clip_sizes,
)
from common.algorithm.learner import ModelSpec, initial_vectors
from common.algorithm.packing import check_vector, parameter_count, unpack_into
from common.algorithm.report import ClientReport, non_finite_metrics
from common.data.normalization import MomentsError, ObservationMoments, StateNormalization, pooled
from common.files import write_json
from common.runs.config import ConfigError, ExperimentConfig
from common.runs.datasets import behaviour_returns, reference_returns
from common.runs.defences import Aggregation, privacy_summary
from common.runs.evaluation import as_policy, evaluate_actor
from common.runs.offline import is_offline, run_task
from common.runs.recorder import (
    NOT_EVALUATED,
    AggregatedRound,
    RunRecorder,
    checkpoint_normalization,
    export_policy,
    load_checkpoint,
    read_metric_rows,
    save_checkpoint,
)
from common.runs.rundir import (
    RUN_RECORD,
    client_levels_by_name,
    client_sizes_by_name,
    new_run_key,
)
from common.seeds import evaluation_seed, sampling_seed
from common.tasks.base import EpisodeStats, Task

log = logging.getLogger("fedora.server")


class RunFailed(RuntimeError):
    """The federation cannot go on to a meaningful policy; the run's summary says why."""


def sample_clients(names: Sequence[str], wanted: int, seed: int, server_round: int) -> list[str]:
    """|N_t| of the clients ``names``, drawn by a generator seeded with the experiment seed and the round from
    the names in sorted order: a seed samples the same clients every time, on either engine."""
    ordered = sorted(names)
    if wanted >= len(ordered):
        return ordered
    picks = np.random.default_rng([sampling_seed(seed), server_round]).choice(len(ordered), size=wanted, replace=False)
    return [ordered[index] for index in sorted(picks)]


def run_key(run_dir: Path) -> str:
    """A random id of the run, made once and kept in ``run.json``: clients scope their saved state by it, so a
    new run starts clean and a resumed one continues."""
    path = run_dir / RUN_RECORD
    record = json.loads(path.read_text()) if path.is_file() else {}
    if "run_key" not in record:  # a run directory made without claim_run_dir (a bare `flwr run .`)
        record["run_key"] = new_run_key()
        write_json(path, record)
    return str(record["run_key"])


def resume_point(run_dir: Path) -> tuple[int, np.ndarray, np.ndarray, tuple[str, str]] | None:
    """The last checkpoint of ``run_dir`` (round, actor, critic, fingerprints), or None; refused, in one line,
    when it is unreadable or metrics.csv lacks rounds it covers (the run's record would have holes)."""
    checkpoint = run_dir / "checkpoints" / "latest.pt"
    if not checkpoint.is_file():
        return None
    point = load_checkpoint(checkpoint)
    metrics = run_dir / "metrics.csv"
    rows, damaged = read_metric_rows(metrics)
    missing = sorted(set(range(1, point[0] + 1)) - {int(row["round"]) for row in rows})
    if missing:
        lines = f"; its line(s) {', '.join(map(str, damaged[:5]))} are damaged" if damaged else ""
        raise ConfigError(
            f"{metrics}: holds no record of {_rounds(missing)}, which {checkpoint} covers (it is after "
            f"round {point[0]}){lines}; restore the file, or start a new run"
        )
    return point


def _rounds(numbers: list[int]) -> str:
    if len(numbers) == 1:
        return f"round {numbers[0]}"
    if numbers == list(range(numbers[0], numbers[-1] + 1)):
        return f"rounds {numbers[0]} to {numbers[-1]}"
    return f"rounds {', '.join(map(str, numbers[:5]))}" + (" ..." if len(numbers) > 5 else "")


class FederatedServer:
    """Holds pi_fed and Q_fed and applies FEDORA's (or a baseline's) aggregation rule."""

    def __init__(
        self,
        config: ExperimentConfig,
        task: Task,
        spec: ModelSpec,
        recorder: RunRecorder,
        actor_vector: np.ndarray,
        critic_vector: np.ndarray,
        completed_rounds: int = 0,
        known_sizes: dict[str, int] | None = None,
        normalization: StateNormalization | None = None,
    ) -> None:
        self.config, self.task, self.spec, self.recorder = config, task, spec, recorder
        # |D_i| the server knows, by client name: a partition on its host, or an operator's declared sizes
        self.known_sizes = known_sizes or {}
        self.run_key = run_key(recorder.run_dir)
        self.actor_vector, self.critic_vector = actor_vector, critic_vector
        self.completed_rounds = completed_rounds  # rounds already done before a resume
        self.fingerprints = (spec.actor_fingerprint(), spec.critic_fingerprint())
        self.actor_length = parameter_count(spec.actor())
        self.critic_length = parameter_count(spec.critic())
        self.evaluation_actor = spec.actor()
        self.aggregation = Aggregation(config, recorder.run_dir, completed_rounds)  # robust or DP rule, if any
        self.normalization = normalization  # state_normalization federated: pooled before round 1, then kept

    @classmethod
    def start(cls, config: ExperimentConfig, run_dir: Path) -> FederatedServer:
        """pi_fed^1 and Q_fed^1 from the seed, or the last checkpoint of ``run_dir`` when it has one."""
        task = run_task(config)
        spec = task.model_spec(config.hidden_sizes)
        actor_vector, critic_vector = initial_vectors(spec, config.seed)
        completed, normalization = 0, None
        point = resume_point(run_dir)
        if point is not None:
            completed, actor_vector, critic_vector, fingerprints = point
            if fingerprints != (spec.actor_fingerprint(), spec.critic_fingerprint()):
                raise ConfigError(
                    f"{run_dir / 'checkpoints' / 'latest.pt'}: checkpoint is for model layout "
                    f"{fingerprints}, not this config's"
                )
            normalization = checkpoint_normalization(run_dir / "checkpoints" / "latest.pt")
        recorder = RunRecorder(
            run_dir,
            config,
            reference_returns(config),
            client_levels_by_name(config),
            resume_after=completed,
            reports_success=task.reports_success,
            behaviour_returns=behaviour_returns(config),
        )
        # task offline: |D_i| is checked only against sizes an operator declares, never read from the clients' data
        known_sizes = dict(config.declared_dataset_sizes) if is_offline(config) else client_sizes_by_name(config)
        return cls(config, task, spec, recorder, actor_vector, critic_vector, completed, known_sizes, normalization)

    @property
    def wants_observation_moments(self) -> bool:
        """Whether the clients must report their observation moments before the next round."""
        return self.config.state_normalization == "federated" and self.normalization is None

    def pool_observation_moments(self, replies: dict[str, object]) -> StateNormalization:
        """The run's mean and std from each client's moments (``.npy`` bytes, as they travel); a malformed
        reply is one warning and left out, like a bad fit reply. None usable: the run fails."""
        usable = []
        for name, blob in sorted(replies.items()):
            try:
                usable.append(ObservationMoments.from_npy(blob, self.spec.obs_dim))
            except MomentsError as error:
                log.warning("leaving the observation moments of %s out of the state normalization: %s", name, error)
        if not usable:
            reason = "state_normalization federated: no client reported usable observation moments"
            self.recorder.fail(reason, self.completed_rounds)
            raise RunFailed(reason)
        self.normalization = pooled(usable)
        log.info(
            "state normalization from %d clients' moments (%d observations)", len(usable), sum(m.count for m in usable)
        )
        return self.normalization

    @property
    def remaining_rounds(self) -> int:
        return max(self.config.rounds - self.completed_rounds, 0)

    def rejection_reason(self, report: ClientReport) -> str | None:
        """Why a reply must not enter the average (garbage, wrong model, non-finite values), or None."""
        for label, vector, fingerprint, expected, length in (
            ("actor", report.update.actor_vector, report.actor_fingerprint, self.fingerprints[0], self.actor_length),
            (
                "critic",
                report.update.critic_vector,
                report.critic_fingerprint,
                self.fingerprints[1],
                self.critic_length,
            ),
        ):
            reason = check_vector(vector, length, fingerprint, expected)
            if reason is not None:
                return f"{label} vector {reason}"
        non_finite = non_finite_metrics(report.metrics)
        if non_finite:
            return f"metric(s) {', '.join(non_finite)} not finite"
        if report.dataset_size <= 0:
            return f"dataset size {report.dataset_size} is not positive"
        known = self.known_sizes.get(report.name)
        if known is not None and report.dataset_size != known:
            return (
                f"dataset size {report.dataset_size} differs from the {known} the server knows for it "
                "(its partition, or declared_dataset_sizes)"
            )
        return None

    def aggregate(self, reports: list[ClientReport], failures: list[str], server_round: int = 0) -> AggregatedRound:
        """w_i from J_i and |D_i|; pi_fed = sum w_i pi_i, Q_fed = sum w_i Q_i. Too few usable replies: keep the
        model."""
        usable, dropped = [], list(failures)
        for report in sorted(reports, key=lambda r: r.name):  # the same sums whatever order replies arrived in
            reason = self.rejection_reason(report)
            if reason is None:
                usable.append(report)
            else:
                log.warning("dropping the reply of %s from this round: %s", report.name, reason)
                dropped.append(report.name)
        if len(usable) < self.config.min_fit_clients:
            log.warning(
                "only %d usable replies (min_fit_clients=%d): keeping the previous federated model",
                len(usable),
                self.config.min_fit_clients,
            )
            return AggregatedRound([], np.zeros(0), np.zeros(0), dropped)
        actor_weights, critic_weights = (
            self.weights(usable, temperature)
            for temperature in (self.config.actor_temperature, self.config.critic_temperature)
        )
        if not (np.all(np.isfinite(actor_weights)) and np.all(np.isfinite(critic_weights))):
            raise RunFailed(
                f"the server's weights are not finite (actor {actor_weights.tolist()}, critic "
                f"{critic_weights.tolist()}); check actor_temperature and critic_temperature"
            )
        actor_vector, critic_vector = self.aggregation.combine(
            usable, actor_weights, critic_weights, self.actor_vector, self.critic_vector, server_round
        )
        if not (np.all(np.isfinite(actor_vector)) and np.all(np.isfinite(critic_vector))):
            raise RunFailed("the federated model is not finite after averaging finite replies")
        self.actor_vector, self.critic_vector = actor_vector, critic_vector
        return AggregatedRound(usable, actor_weights, critic_weights, dropped)

    def weights(self, reports: list[ClientReport], temperature: float) -> np.ndarray:
        """w_i ∝ |D_i| exp(beta J_i) (or the baseline's rule), with the trust guard and the cap when configured."""
        config = self.config
        values = [r.metrics.policy_value for r in reports]
        sizes = np.array([r.dataset_size for r in reports], dtype=np.float64)
        if config.value_guard:
            sizes = clip_sizes(sizes, config.dataset_size_ratio)
        assert config.weighting is not None  # resolve() filled it from the algorithm's preset
        try:
            weights = client_weights(
                values,
                sizes,
                temperature,
                config.weighting,
                guard_band=config.value_guard_band if config.value_guard else None,
                mean_rewards=[r.metrics.dataset_mean_reward for r in reports],
            )
        except ValueError as error:  # a reward-based rule on rewards it is not defined for
            raise RunFailed(f"weighting {config.weighting!r}: {error}") from None
        if config.max_client_weight * len(reports) < 1.0:
            log.warning(
                "%d usable replies cannot meet max_client_weight=%g: weighting them evenly",
                len(reports),
                config.max_client_weight,
            )
        return cap_weights(weights, config.max_client_weight)

    def complete_round(
        self, server_round: int, reports: list[ClientReport], failures: list[str], round_wall_s: float
    ) -> str:
        """The end of round ``server_round`` (counted from the run's start), in order: aggregate, evaluate when
        due, record, checkpoint; after the last round, export the policy and write the summary. Returns the
        round's progress line; raises :class:`RunFailed` (after writing a failed summary) when the round
        cannot be aggregated into a finite model."""
        try:
            aggregated = self.aggregate(reports, failures, server_round)
        except RunFailed as error:
            self.recorder.fail(str(error), server_round)
            raise
        is_last = server_round >= self.config.rounds
        evaluation = None
        if self.task.evaluates_online and (server_round % self.config.eval_every == 0 or is_last):
            episodes = self.config.final_eval_episodes if is_last else self.config.eval_episodes
            evaluation = self.evaluate(episodes, evaluation_seed(self.config.seed, server_round)) if episodes else None
        line = self.recorder.record_round(server_round, aggregated, evaluation, round_wall_s)
        save_checkpoint(
            self.recorder.run_dir,
            server_round,
            self.actor_vector,
            self.critic_vector,
            self.fingerprints,
            self.normalization,
        )
        self.completed_rounds = server_round
        if is_last:
            line += "\n" + self.finish(server_round, evaluation)
        return line

    def finish(self, final_round: int, evaluation: EpisodeStats | None = None) -> str:
        """Export the final policy and write the summary; a federation to which no client ever contributed
        fails instead. Also what a resumed run whose last round was checkpointed, but not summarised, does."""
        participants = self.recorder.participants()
        never_used = sorted(set(self.recorder.client_levels) - participants)
        extra = {"clients_never_used": never_used, **privacy_summary(self.config, final_round)}
        if not participants:
            summary = self.recorder.fail(
                "no round aggregated any client reply, so the federated model is still "
                "the initial one (see dropped_clients in metrics.csv and the logs)",
                final_round,
                extra,
            )
            return f"run failed: {summary['reason']}"
        if evaluation is None and self.task.evaluates_online:
            evaluation = self.evaluate(self.config.final_eval_episodes, evaluation_seed(self.config.seed, final_round))
        self.export_final_policy()
        summary = self.recorder.finish(evaluation, final_round, extra)
        absent = f"; never took part: {', '.join(never_used)}" if never_used else ""
        if evaluation is None:
            return f"final: {NOT_EVALUATED}; policy exported to {self.recorder.run_dir / 'policy.npz'}{absent}"
        score = summary["final_normalized_score"]
        scored = (
            "no normalized score (no reference returns)"
            if score is None or math.isnan(score)
            else f"normalized score {score:.1f}"
        )
        return (
            f"final: return {summary['final_return']:.2f}, {scored} over {self.config.final_eval_episodes} "
            f"episodes{absent}"
        )

    def evaluate(self, episodes: int, seed: int) -> EpisodeStats:
        unpack_into(self.evaluation_actor, self.actor_vector)
        return evaluate_actor(self.task, self.evaluation_actor, episodes, seed, self.normalization)

    def export_final_policy(self) -> Path:
        unpack_into(self.evaluation_actor, self.actor_vector)
        path = export_policy(self.recorder.run_dir, self.evaluation_actor, self.normalization)
        self.task.plot_policies(
            self.recorder.run_dir / "trajectories.png",
            {f"learned: {self.config.algorithm}": as_policy(self.evaluation_actor, self.normalization)},
        )
        return path
