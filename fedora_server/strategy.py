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

from flwr.common import (
    FitIns,
    FitRes,
    GetPropertiesIns,
    Parameters,
    Scalar,
    ndarrays_to_parameters,
    parameters_to_ndarrays,
)
from flwr.common.logger import log
from flwr.server.client_manager import ClientManager
from flwr.server.client_proxy import ClientProxy
from flwr.server.strategy import Strategy

from common.algorithm.report import ClientReport, ReportError
from common.runs.config import to_json
from common.runs.server import FederatedServer, sample_clients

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
        self.round_started = time.monotonic()
        self.sampled: list[str] = []  # node ids asked to fit this round
        self.names: dict[str, str] = {}  # node id -> the client name recorded for it
        self.owners: dict[str, str] = {}  # client name -> the node id that holds it
        self.connected: set[str] = set()  # node ids available when this round was configured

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
        self.connected = set(client_manager.all())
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
        self.learn_names([proxy for cid, proxy in available.items() if cid not in self.names], round_number)
        by_key = {self.names.get(cid, f"~{cid}"): proxy for cid, proxy in available.items()}  # unnamed sort last
        return [by_key[key] for key in sample_clients(list(by_key), wanted, self.config.seed, round_number)]

    def learn_names(self, proxies: list[ClientProxy], round_number: int) -> None:
        """Ask new nodes their client name."""
        def ask(proxy: ClientProxy) -> tuple[ClientProxy, object]:
            try:
                reply = proxy.get_properties(GetPropertiesIns({}), timeout=self.config.round_timeout_s,
                                             group_id=round_number)
            except Exception as error:  # a node that cannot answer is ordered by its id instead
                return proxy, error
            return proxy, reply.properties.get("client-name")

        with ThreadPoolExecutor(max_workers=max(1, len(proxies))) as pool:
            for proxy, name in pool.map(ask, proxies):
                if isinstance(name, str) and name:
                    self.record_name(proxy.cid, name)

    def record_name(self, cid: str, claimed: str) -> str:
        """The name recorded for node ``cid``: the one it claims, unless another connected node holds it (then
        ``node-<id>``, so two nodes never share one metrics column). A restarted SuperNode comes back with a
        new node id; its name passes to it once the old node is gone."""
        if cid in self.names:
            return self.names[cid]
        if claimed and self.owners.get(claimed) not in (None, cid) and self.owners[claimed] not in self.connected:
            self.names.pop(self.owners.pop(claimed), None)
        owner = self.owners.setdefault(claimed, cid) if claimed else None
        if owner == cid:
            self.names[cid] = claimed
        else:
            self.names[cid] = f"node-{cid}"
            if claimed:
                log(WARNING, "node %s claims the client name %r of node %s: recorded as %s", cid, claimed, owner,
                    self.names[cid])
        return self.names[cid]

    def aggregate_fit(self, server_round: int, results: list[tuple[ClientProxy, FitRes]],
                      failures: list) -> tuple[Parameters | None, dict[str, Scalar]]:
        reports, unreadable = [], []
        for proxy, fit_res in results:
            report = to_client_report(proxy, fit_res)
            if report is None:
                unreadable.append(self.names.get(proxy.cid, f"node-{proxy.cid}"))
            else:
                reports.append(dataclasses.replace(report, name=self.record_name(proxy.cid, report.name)))
        answered = {proxy.cid for proxy, _ in results}
        lost = [self.names.get(cid, f"node-{cid}") for cid in self.sampled if cid not in answered]
        round_number = self.absolute_round(server_round)
        if failures or lost:
            log(WARNING, "round %d: %d client(s) failed or timed out: %s (%s)", round_number,
                len(lost), ", ".join(lost), "; ".join(str(f) for f in failures if not isinstance(f, tuple)))
        line = self.server.complete_round(round_number, reports, lost + unreadable,
                                          time.monotonic() - self.round_started)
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


def to_client_report(proxy: ClientProxy, fit_res: FitRes) -> ClientReport | None:
    """A Flower reply as a ClientReport; None (and a warning) if it is not even shaped like one."""
    try:
        return ClientReport.from_wire(parameters_to_ndarrays(fit_res.parameters), fit_res.num_examples,
                                      fit_res.metrics)
    except (ReportError, ValueError, TypeError) as error:
        log(WARNING, "dropping an unreadable reply from node %s: %s", proxy.cid, error)
        return None
