"""A FedoraStrategy over a small pendulum federation, and client replies built by hand for its rounds."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from flwr.common import Code, FitRes, Status, ndarrays_to_parameters
from flwr.server.client_proxy import ClientProxy

from common.algorithm.learner import ModelSpec, initial_vectors
from common.runs.config import load_config
from common.runs.recorder import RunRecorder
from common.runs.server import FederatedServer
from common.tasks import get_task
from fedora_server.strategy import FedoraStrategy

SPEC = ModelSpec(obs_dim=3, action_dim=1, max_action=2.0, hidden_sizes=(8, 8))


class NamedProxy(ClientProxy):
    """Only the node id is used by the strategy; the RPC methods are never called in these tests."""

    def get_properties(self, *args, **kwargs):
        raise NotImplementedError

    def get_parameters(self, *args, **kwargs):
        raise NotImplementedError

    def fit(self, *args, **kwargs):
        raise NotImplementedError

    def evaluate(self, *args, **kwargs):
        raise NotImplementedError

    def reconnect(self, *args, **kwargs):
        raise NotImplementedError


def make_strategy(tmp_path, **overrides) -> FedoraStrategy:
    config = load_config(
        None,
        [
            "task=pendulum",
            "hidden_sizes=8,8",
            "client_mix={expert: 2, random: 2}",
            "rounds=3",
            *[f"{k}={v}" for k, v in overrides.items()],
        ],
    )
    recorder = RunRecorder(tmp_path, config, (-1200.0, -150.0))
    server = FederatedServer(config, get_task("pendulum"), SPEC, recorder, *initial_vectors(SPEC, 0))
    return FedoraStrategy(server)


def reply(
    name: str, actor: np.ndarray, critic: np.ndarray, value: float, size: int = 100, actor_fp: str | None = None
) -> tuple[ClientProxy, FitRes]:
    metrics = {
        "client-name": name,
        "policy-value": value,
        "federated-policy-value": 0.0,
        "local-decay": 1.0,
        "local-steps": 7,
        "critic-loss": 0.1,
        "actor-loss": 0.2,
        "bc-loss": 0.3,
        "dataset-mean-reward": 1.0,
        "actor-fingerprint": actor_fp or SPEC.actor_fingerprint(),
        "critic-fingerprint": SPEC.critic_fingerprint(),
    }
    return NamedProxy(name), FitRes(Status(Code.OK, ""), ndarrays_to_parameters([actor, critic]), size, metrics)


@contextmanager
def logged_messages() -> Iterator[list[str]]:
    """Every message the strategy and the server log meanwhile (whatever their loggers' propagation)."""
    messages: list[str] = []
    handler = logging.Handler(logging.DEBUG)
    handler.emit = lambda record: messages.append(record.getMessage())  # type: ignore[method-assign]
    loggers = [logging.getLogger(name) for name in ("flwr", "fedora.server")]
    for logger in loggers:
        logger.addHandler(handler)
    try:
        yield messages
    finally:
        for logger in loggers:
            logger.removeHandler(handler)
