"""The server's side of a round, free of Flower: check replies, weight them, average, evaluate, record.

``fedora_server.strategy.FedoraStrategy`` turns Flower messages into
:class:`ClientReply` objects and calls :class:`FederatedServer`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from common.aggregation import cap_weights, client_weights, clip_to_robust_band, weighted_average
from common.config import ExperimentConfig
from common.evaluation import evaluate_actor
from common.fedora import ModelSpec
from common.packing import check_vector, parameter_count, unpack_into
from common.reporting import ClientRound, RunRecorder, export_policy, save_checkpoint
from common.tasks import Task

log = logging.getLogger("fedora.server")


@dataclass(frozen=True)
class ClientReply:
    name: str
    actor_vector: np.ndarray
    critic_vector: np.ndarray
    dataset_size: int
    policy_value: float
    federated_policy_value: float
    local_decay: float
    critic_loss: float
    actor_loss: float
    bc_loss: float
    actor_fingerprint: str
    critic_fingerprint: str


@dataclass(frozen=True)
class RoundOutcome:
    actor_vector: np.ndarray
    critic_vector: np.ndarray
    clients: list[ClientRound]
    dropped: list[str]


class FederatedServer:
    """Holds pi_fed and Q_fed and applies FEDORA's (or a baseline's) aggregation rule."""

    def __init__(self, config: ExperimentConfig, task: Task, spec: ModelSpec, recorder: RunRecorder,
                 actor_vector: np.ndarray, critic_vector: np.ndarray) -> None:
        self.config, self.task, self.spec, self.recorder = config, task, spec, recorder
        self.actor_vector, self.critic_vector = actor_vector, critic_vector
        self.fingerprints = (spec.actor_fingerprint(), spec.critic_fingerprint())
        self.actor_length = parameter_count(spec.actor())
        self.critic_length = parameter_count(spec.critic())
        self.evaluation_actor = spec.actor()

    def rejection_reason(self, reply: ClientReply) -> str | None:
        """Why a reply must not enter the average (garbage, wrong model, non-finite metrics), or None."""
        for label, vector, fingerprint, expected, length in (
            ("actor", reply.actor_vector, reply.actor_fingerprint, self.fingerprints[0], self.actor_length),
            ("critic", reply.critic_vector, reply.critic_fingerprint, self.fingerprints[1], self.critic_length),
        ):
            reason = check_vector(vector, length, fingerprint, expected)
            if reason is not None:
                return f"{label} vector {reason}"
        if not math.isfinite(reply.policy_value):
            return f"policy value J_i = {reply.policy_value} is not finite"
        if reply.dataset_size <= 0:
            return f"dataset size {reply.dataset_size} is not positive"
        return None

    def aggregate(self, replies: list[ClientReply], failures: list[str]) -> RoundOutcome:
        """w_i from J_i and |D_i|; pi_fed = sum w_i pi_i, Q_fed = sum w_i Q_i. No usable reply: keep the model."""
        usable, dropped = [], list(failures)
        for reply in replies:
            reason = self.rejection_reason(reply)
            if reason is None:
                usable.append(reply)
            else:
                log.warning("dropping the reply of %s from this round: %s", reply.name, reason)
                dropped.append(reply.name)
        if len(usable) < self.config.min_fit_clients:
            log.warning("only %d usable replies (min_fit_clients=%d): keeping the previous federated model",
                        len(usable), self.config.min_fit_clients)
            return RoundOutcome(self.actor_vector, self.critic_vector, [], dropped)
        values = np.array([r.policy_value for r in usable])
        if self.config.value_guard:
            values = clip_to_robust_band(values, self.config.value_guard_band)
        sizes = [r.dataset_size for r in usable]
        actor_weights, critic_weights = (
            cap_weights(client_weights(values, sizes, temperature, self.config.weighting), self.config.max_client_weight)
            for temperature in (self.config.actor_temperature, self.config.critic_temperature))
        self.actor_vector = weighted_average([r.actor_vector for r in usable], actor_weights)
        if self.config.federate_critic:
            self.critic_vector = weighted_average([r.critic_vector for r in usable], critic_weights)
        clients = [
            ClientRound(r.name, r.dataset_size, r.policy_value, r.federated_policy_value, r.local_decay,
                        r.critic_loss, r.actor_loss, r.bc_loss, float(wa), float(wc))
            for r, wa, wc in zip(usable, actor_weights, critic_weights)
        ]
        return RoundOutcome(self.actor_vector, self.critic_vector, clients, dropped)

    def evaluate(self, episodes: int, seed: int) -> dict[str, float]:
        unpack_into(self.evaluation_actor, self.actor_vector)
        return evaluate_actor(self.task, self.evaluation_actor, episodes, seed)

    def checkpoint(self, server_round: int) -> Path:
        return save_checkpoint(self.recorder.run_dir, server_round, self.actor_vector, self.critic_vector,
                               self.fingerprints)

    def export_final_policy(self) -> Path:
        unpack_into(self.evaluation_actor, self.actor_vector)
        path = export_policy(self.recorder.run_dir, self.evaluation_actor)
        plot_task_figure(self.task, self.recorder.run_dir, {f"learned: {self.config.algorithm}": self.evaluation_actor})
        return path


def plot_task_figure(task: Task, run_dir: Path, actors: dict[str, torch.nn.Module]) -> None:
    """Task-specific figure of the final policies; TurtleBot draws the paper's trajectory plot."""
    if task.name != "turtlebot":
        return
    from common.turtlebot_plot import plot_run_trajectories

    def as_policy(actor: torch.nn.Module):
        @torch.no_grad()
        def act(observation):
            return actor(torch.as_tensor(observation, dtype=torch.float32)[None])[0].numpy()
        return act

    plot_run_trajectories(run_dir / "trajectories.png", {name: as_policy(actor) for name, actor in actors.items()})


def load_checkpoint(path: Path) -> tuple[int, np.ndarray, np.ndarray, tuple[str, str]]:
    payload = torch.load(path, weights_only=True)
    return (int(payload["round"]), payload["actor"].numpy(), payload["critic"].numpy(),
            (str(payload["actor_fingerprint"]), str(payload["critic_fingerprint"])))
