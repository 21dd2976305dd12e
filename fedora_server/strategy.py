"""FedoraStrategy: Flower's classic Strategy hooks around :class:`common.runs.server.FederatedServer`.

One round, as the server sees it: sample |N_t| clients, send [pi_fed, Q_fed] plus
the resolved experiment config, receive [pi_i, Q_i] with J_i and |D_i| as client
reports, and hand them to the server's round, which weights, averages, evaluates
(reporting only), records and checkpoints.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from logging import INFO, WARNING

import numpy as np
from flwr.common import (
    FitIns,
    FitRes,
    GetPropertiesIns,
    Parameters,
    Scalar,
    ndarrays_to_parameters,
)
from flwr.common.logger import log
from flwr.server.client_manager import ClientManager
from flwr.server.client_proxy import ClientProxy
from flwr.server.strategy import Strategy

from common.algorithm.packing import PackingError, vector_from_npy
from common.algorithm.report import ClientReport, ReportError, claimed_name, one_line
from common.runs.config import to_json
from common.runs.server import FederatedServer, sample_clients
from fedora_server.names import ClientNames

FIRST_ROUND_WAIT_S = 120  # how long round 1 waits for every client to connect before starting with fewer


class FedoraStrategy(Strategy):
    def __init__(self, server: FederatedServer) -> None:
        self.server = server
        self.config = server.config
        self.start_round = server.completed_rounds  # rounds already completed before a resume
        self.fit_config: dict[str, Scalar] = {
            "experiment": to_json(self.config),
            "max-action": server.spec.max_action,
            "obs-dim": server.spec.obs_dim,
            "action-dim": server.spec.action_dim,
            "actor-fingerprint": server.fingerprints[0],
            "critic-fingerprint": server.fingerprints[1],
            "run-key": server.run_key,
        }
        if server.spec.action_low is not None and server.spec.action_high is not None:  # per-dimension bounds
            self.fit_config["action-low"] = ",".join(repr(v) for v in server.spec.action_low)
            self.fit_config["action-high"] = ",".join(repr(v) for v in server.spec.action_high)
        if server.normalization is not None:  # a resumed run keeps the numbers its checkpoint holds
            self.send_normalization()
        self.round_started = time.monotonic()
        self.sampled: list[str] = []  # node ids asked to fit this round
        self.client_names = ClientNames()
        self.connected: set[str] = set()  # node ids available when this round was configured

    def send_normalization(self) -> None:
        """Every round's fit config carries the run's observation mean and std."""
        assert self.server.normalization is not None
        self.fit_config["observation-mean"], self.fit_config["observation-std"] = self.server.normalization.to_wire()

    def absolute_round(self, server_round: int) -> int:
        return self.start_round + server_round

    def initialize_parameters(self, client_manager: ClientManager) -> Parameters | None:
        return ndarrays_to_parameters([self.server.actor_vector, self.server.critic_vector])

    def configure_fit(
        self, server_round: int, parameters: Parameters, client_manager: ClientManager
    ) -> list[tuple[ClientProxy, FitIns]]:
        self.round_started = time.monotonic()
        if server_round == 1:
            client_manager.wait_for(self.config.num_clients, timeout=FIRST_ROUND_WAIT_S)
        available = client_manager.num_available()
        if available < self.config.min_fit_clients:
            client_manager.wait_for(self.config.min_fit_clients, timeout=self.config.round_timeout_s)
            available = client_manager.num_available()
        wanted = min(self.config.clients_per_round, available)
        if wanted < self.config.clients_per_round:
            log(
                WARNING,
                "round %d: only %d of %d clients available",
                self.absolute_round(server_round),
                available,
                self.config.clients_per_round,
            )
        self.connected = set(client_manager.all())
        if self.server.wants_observation_moments:
            self.collect_observation_moments(client_manager, self.absolute_round(server_round))
        clients = self.sample(client_manager, wanted, self.absolute_round(server_round))
        fit_ins = FitIns(parameters, {**self.fit_config, "server-round": self.absolute_round(server_round)})
        self.sampled = [client.cid for client in clients]
        return [(client, fit_ins) for client in clients]

    def sample(self, client_manager: ClientManager, wanted: int, round_number: int) -> list[ClientProxy]:
        """|N_t| clients by :func:`sample_clients`, from the available clients ordered by name (asked once;
        Flower's node ids are random per run, names are not)."""
        available = client_manager.all()
        if wanted >= len(available):
            return list(available.values())
        self.learn_names([proxy for cid, proxy in available.items() if cid not in self.client_names], round_number)
        by_key = {self.client_names.sort_key(cid): proxy for cid, proxy in available.items()}
        return [by_key[key] for key in sample_clients(list(by_key), wanted, self.config.seed, round_number)]

    def learn_names(self, proxies: list[ClientProxy], round_number: int) -> None:
        """Ask new nodes their client name; a node that cannot answer is ordered by its id instead."""
        for proxy, properties in self.ask_properties(proxies, {}, round_number):
            name = properties.get("client-name") if isinstance(properties, dict) else None
            if isinstance(name, str) and name:
                self.client_names.record(proxy.cid, name, self.connected)

    def collect_observation_moments(self, client_manager: ClientManager, round_number: int) -> None:
        """state_normalization federated, before the first round: every connected client's observation count,
        sum and sum of squares (no row of its data), pooled by the server into the mean and std sent from now."""
        replies: dict[str, object] = {}
        proxies = list(client_manager.all().values())
        for proxy, properties in self.ask_properties(proxies, {"observation-moments": True}, round_number):
            if isinstance(properties, Exception):
                reason = one_line(str(properties))
                log(WARNING, "node %s sent no observation moments (left out): %s", proxy.cid, reason)
                continue
            name = properties.get("client-name")
            if isinstance(name, str) and name:
                self.client_names.record(proxy.cid, name, self.connected)
            replies[self.client_names.name_of(proxy.cid)] = properties.get("observation-moments")
        self.server.pool_observation_moments(replies)
        self.send_normalization()

    def ask_properties(
        self, proxies: list[ClientProxy], ask: dict[str, Scalar], round_number: int
    ) -> list[tuple[ClientProxy, dict[str, Scalar] | Exception]]:
        """Every proxy's get_properties reply (or what it raised), asked at once."""

        def one(proxy: ClientProxy) -> tuple[ClientProxy, dict[str, Scalar] | Exception]:
            try:
                reply = proxy.get_properties(
                    GetPropertiesIns(dict(ask)), timeout=self.config.round_timeout_s, group_id=round_number
                )
            except Exception as error:
                return proxy, error
            return proxy, dict(reply.properties)

        with ThreadPoolExecutor(max_workers=max(1, len(proxies))) as pool:
            return list(pool.map(one, proxies))

    def aggregate_fit(
        self, server_round: int, results: list[tuple[ClientProxy, FitRes]], failures: list
    ) -> tuple[Parameters | None, dict[str, Scalar]]:
        reports, unreadable = [], []
        lengths = (self.server.actor_length, self.server.critic_length)
        for proxy, fit_res in results:
            name = self.client_names.record(proxy.cid, claimed_name(fit_res.metrics), self.connected)
            report = to_client_report(name, proxy.cid, fit_res, lengths)
            if report is None:
                unreadable.append(name)
            else:
                reports.append(dataclasses.replace(report, name=name))
        answered = {proxy.cid for proxy, _ in results}
        lost = [self.client_names.name_of(cid) for cid in self.sampled if cid not in answered]
        round_number = self.absolute_round(server_round)
        if failures or lost:
            errors = "; ".join(one_line(str(f)) for f in failures if not isinstance(f, tuple))  # may quote a client
            log(
                WARNING,
                "round %d: %d client(s) failed or timed out: %s (%s)",
                round_number,
                len(lost),
                ", ".join(lost),
                errors,
            )
        line = self.server.complete_round(
            round_number, reports, lost + unreadable, time.monotonic() - self.round_started
        )
        for part in line.splitlines():
            log(INFO, "%s", part)
        parameters = ndarrays_to_parameters([self.server.actor_vector, self.server.critic_vector])
        return parameters, {}

    def configure_evaluate(self, server_round: int, parameters: Parameters, client_manager: ClientManager) -> list:
        return []  # clients report everything in their fit reply: no evaluate round-trip

    def aggregate_evaluate(self, server_round: int, results: list, failures: list) -> tuple[float | None, dict]:
        return None, {}

    def evaluate(self, server_round: int, parameters: Parameters) -> tuple[float, dict[str, Scalar]] | None:
        """Nothing: the server's round evaluates the federated policy when it is due (complete_round)."""
        return None


def to_client_report(name: str, cid: str, fit_res: FitRes, lengths: tuple[int, int]) -> ClientReport | None:
    """A Flower reply as a ClientReport; None (and a warning) if it is not even shaped like one. Anything
    wrong with one reply (an exception of any kind) drops that reply, never the round."""
    try:
        tensors = fit_res.parameters.tensors
        if len(tensors) != 2:
            raise ReportError(f"parameters: expected 2 vectors (actor, critic), got {len(tensors)}")
        vectors = [
            read_vector(label, blob, length) for label, blob, length in zip(("actor", "critic"), tensors, lengths)
        ]
        return ClientReport.from_wire(vectors, fit_res.num_examples, fit_res.metrics)
    except Exception as error:
        log(WARNING, "dropping the reply of %s (node %s), unreadable: %s", name, cid, one_line(str(error)))
        return None


def read_vector(label: str, blob: bytes, length: int) -> np.ndarray:
    try:
        return vector_from_npy(blob, length)
    except PackingError as error:
        raise ReportError(f"{label} vector: {error}") from None
