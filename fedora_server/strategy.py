"""FedoraStrategy: Flower's classic Strategy hooks around :class:`common.federation.FederatedServer`.

One round, as the server sees it: sample |N_t| clients, send [pi_fed, Q_fed] plus
the resolved experiment config, receive [pi_i, Q_i] with J_i and |D_i|, weight,
average, then evaluate the federated policy online (reporting only).
"""

from __future__ import annotations

import time
from logging import INFO, WARNING

from flwr.common import FitIns, FitRes, Parameters, Scalar, ndarrays_to_parameters, parameters_to_ndarrays
from flwr.common.logger import log
from flwr.server.client_manager import ClientManager
from flwr.server.client_proxy import ClientProxy
from flwr.server.strategy import Strategy

from common.config import to_json
from common.federation import ClientReply, FederatedServer

FIRST_ROUND_WAIT_S = 120  # how long round 1 waits for every client to connect before starting with fewer


class FedoraStrategy(Strategy):
    def __init__(self, server: FederatedServer, start_round: int = 0) -> None:
        self.server = server
        self.config = server.config
        self.start_round = start_round  # rounds already completed before a resume
        self.fit_config: dict[str, Scalar] = {
            "experiment": to_json(self.config),
            "max-action": server.spec.max_action,
            "obs-dim": server.spec.obs_dim,
            "action-dim": server.spec.action_dim,
            "actor-fingerprint": server.fingerprints[0],
            "critic-fingerprint": server.fingerprints[1],
        }
        self.round_started = time.monotonic()
        self.last_outcome = None
        self.sampled: list[str] = []  # node ids asked to fit this round
        self.names: dict[str, str] = {}  # node id -> client name, learnt from replies, to name lost clients

    def absolute_round(self, server_round: int) -> int:
        return self.start_round + server_round

    def initialize_parameters(self, client_manager: ClientManager) -> Parameters | None:
        return ndarrays_to_parameters([self.server.actor_vector, self.server.critic_vector])

    def configure_fit(self, server_round: int, parameters: Parameters,
                      client_manager: ClientManager) -> list[tuple[ClientProxy, FitIns]]:
        self.round_started = time.monotonic()
        if server_round == 1:
            client_manager.wait_for(self.config.num_clients, timeout=FIRST_ROUND_WAIT_S)
        available = client_manager.num_available()
        if available < self.config.min_fit_clients:
            client_manager.wait_for(self.config.min_fit_clients, timeout=self.config.round_timeout_s)
            available = client_manager.num_available()
        wanted = min(self.config.clients_per_round, available)
        if wanted < self.config.clients_per_round:
            log(WARNING, "round %d: only %d of %d clients available", self.absolute_round(server_round), available,
                self.config.clients_per_round)
        clients = client_manager.sample(num_clients=wanted, min_num_clients=min(wanted, self.config.min_fit_clients))
        fit_ins = FitIns(parameters, {**self.fit_config, "server-round": self.absolute_round(server_round)})
        self.sampled = [client.cid for client in clients]
        return [(client, fit_ins) for client in clients]

    def aggregate_fit(self, server_round: int, results: list[tuple[ClientProxy, FitRes]],
                      failures: list) -> tuple[Parameters | None, dict[str, Scalar]]:
        replies, unreadable = [], []
        for proxy, fit_res in results:
            reply = to_client_reply(proxy, fit_res)
            if reply is None:
                unreadable.append(self.names.get(proxy.cid, f"node-{proxy.cid}"))
            else:
                self.names[proxy.cid] = reply.name
                replies.append(reply)
        answered = {proxy.cid for proxy, _ in results}
        lost = [self.names.get(cid, f"node-{cid}") for cid in self.sampled if cid not in answered]
        if failures or lost:
            log(WARNING, "round %d: %d client(s) failed or timed out: %s (%s)", self.absolute_round(server_round),
                len(lost), ", ".join(lost), "; ".join(str(f) for f in failures if not isinstance(f, tuple)))
        self.last_outcome = self.server.aggregate(replies, lost + unreadable)
        parameters = ndarrays_to_parameters([self.server.actor_vector, self.server.critic_vector])
        return parameters, {"clients-used": len(self.last_outcome.clients)}

    def configure_evaluate(self, server_round: int, parameters: Parameters, client_manager: ClientManager) -> list:
        return []  # clients report everything in their fit reply: no evaluate round-trip

    def aggregate_evaluate(self, server_round: int, results: list, failures: list) -> tuple[float | None, dict]:
        return None, {}

    def evaluate(self, server_round: int, parameters: Parameters) -> tuple[float, dict[str, Scalar]] | None:
        """Flower calls this after every aggregation (and once with round 0, before training)."""
        if server_round == 0 or self.last_outcome is None:
            return None
        round_number = self.absolute_round(server_round)
        is_last = round_number >= self.config.rounds
        evaluation = None
        if round_number % self.config.eval_every == 0 or is_last:
            episodes = self.config.final_eval_episodes if is_last else self.config.eval_episodes
            evaluation = self.server.evaluate(episodes, seed=self.config.seed * 7919 + round_number) if episodes else None
        outcome = self.last_outcome
        line = self.server.recorder.record_round(round_number, outcome.clients, outcome.dropped, evaluation,
                                                 time.monotonic() - self.round_started)
        log(INFO, "%s", line)
        self.server.checkpoint(round_number)
        if is_last:
            self.server.export_final_policy()
            summary = self.server.recorder.finish(evaluation, round_number)
            log(INFO, "final: return %.2f, normalized score %.1f over %d episodes", summary["final_return"],
                summary["final_normalized_score"], self.config.final_eval_episodes)
        if evaluation is None:
            return None
        return -evaluation["mean_return"], {"server-return": evaluation["mean_return"]}


def to_client_reply(proxy: ClientProxy, fit_res: FitRes) -> ClientReply | None:
    """A Flower reply as a ClientReply; None (and a warning) if it is not even shaped like one."""
    metrics = fit_res.metrics
    try:
        vectors = parameters_to_ndarrays(fit_res.parameters)
        if len(vectors) != 2:
            raise ValueError(f"expected 2 vectors (actor, critic), got {len(vectors)}")
        return ClientReply(
            name=str(metrics.get("client-name", f"node-{proxy.cid}")),
            actor_vector=vectors[0],
            critic_vector=vectors[1],
            dataset_size=int(fit_res.num_examples),
            policy_value=float(metrics["policy-value"]),
            federated_policy_value=float(metrics["federated-policy-value"]),
            local_decay=float(metrics["local-decay"]),
            critic_loss=float(metrics["critic-loss"]),
            actor_loss=float(metrics["actor-loss"]),
            bc_loss=float(metrics["bc-loss"]),
            actor_fingerprint=str(metrics["actor-fingerprint"]),
            critic_fingerprint=str(metrics["critic-fingerprint"]),
        )
    except (KeyError, ValueError, TypeError) as error:
        log(WARNING, "dropping an unreadable reply from node %s: %s", proxy.cid, error)
        return None
