"""The strategy's aggregation: bad replies are dropped with a warning, the round completes with the rest."""

from __future__ import annotations

import logging

import numpy as np
from flwr.common import (
    Code,
    FitRes,
    Status,
    ndarrays_to_parameters,
    parameters_to_ndarrays,
)
from flwr.server.client_proxy import ClientProxy

from common.algorithm.aggregation import client_weights, weighted_average
from common.algorithm.learner import ModelSpec, initial_vectors
from common.runs.config import load_config
from common.runs.recorder import RunRecorder
from common.runs.server import FederatedServer
from common.tasks import get_task
from fedora_server.strategy import FedoraStrategy

SPEC = ModelSpec(obs_dim=3, action_dim=1, max_action=2.0, hidden_sizes=(8, 8))


class NamedProxy(ClientProxy):
    """Only the node id is used by the strategy; the RPC methods are never called in these tests."""

    def get_properties(self, *args, **kwargs): raise NotImplementedError
    def get_parameters(self, *args, **kwargs): raise NotImplementedError
    def fit(self, *args, **kwargs): raise NotImplementedError
    def evaluate(self, *args, **kwargs): raise NotImplementedError
    def reconnect(self, *args, **kwargs): raise NotImplementedError


def make_strategy(tmp_path, **overrides) -> FedoraStrategy:
    config = load_config(None, ["task=pendulum", "hidden_sizes=8,8", "client_mix={expert: 2, random: 2}", "rounds=3",
                                *[f"{k}={v}" for k, v in overrides.items()]])
    recorder = RunRecorder(tmp_path, config, (-1200.0, -150.0))
    server = FederatedServer(config, get_task("pendulum"), SPEC, recorder, *initial_vectors(SPEC, 0))
    return FedoraStrategy(server)


def reply(name: str, actor: np.ndarray, critic: np.ndarray, value: float, size: int = 100,
          actor_fp: str | None = None) -> tuple[ClientProxy, FitRes]:
    metrics = {"client-name": name, "policy-value": value, "federated-policy-value": 0.0, "local-decay": 1.0,
               "local-steps": 7, "critic-loss": 0.1, "actor-loss": 0.2, "bc-loss": 0.3, "dataset-mean-reward": 1.0,
               "actor-fingerprint": actor_fp or SPEC.actor_fingerprint(),
               "critic-fingerprint": SPEC.critic_fingerprint()}
    return NamedProxy(name), FitRes(Status(Code.OK, ""), ndarrays_to_parameters([actor, critic]), size, metrics)


def test_aggregation_uses_fedora_weights_and_drops_every_kind_of_bad_reply(tmp_path, caplog):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    good_a = reply("good-a", actor, critic, value=10.0, size=100)
    good_b = reply("good-b", actor + 1, critic + 1, value=20.0, size=300)
    nan_actor = actor.copy()
    nan_actor[0] = np.nan
    inf_critic = critic.copy()
    inf_critic[-1] = np.inf
    bad = [reply("nan", nan_actor, critic, 1.0), reply("inf", actor, inf_critic, 1.0),
           reply("short", actor[:-3], critic, 1.0), reply("fingerprint", actor, critic, 1.0, actor_fp="other/v9"),
           reply("lying-nan-value", actor, critic, float("nan"))]
    with caplog.at_level(logging.WARNING):
        parameters, _ = strategy.aggregate_fit(1, [good_a, *bad, good_b], [])
    new_actor, new_critic = parameters_to_ndarrays(parameters)
    weights = client_weights([10.0, 20.0], [100, 300], 0.1)
    np.testing.assert_allclose(new_actor, weighted_average([actor, actor + 1], weights), rtol=1e-6)
    np.testing.assert_allclose(new_critic, weighted_average([critic, critic + 1], weights), rtol=1e-6)
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == 2 and row["policy_value/good-a"] == 10.0 and row["policy_value/good-b"] == 20.0
    assert sorted(row["dropped_clients"].split()) == sorted(["nan", "inf", "short", "fingerprint", "lying-nan-value"])
    for name in ("nan", "inf", "short", "fingerprint", "lying-nan-value"):
        assert f"dropping the reply of {name}" in caplog.text


def test_round_without_usable_replies_keeps_the_previous_model(tmp_path):
    strategy = make_strategy(tmp_path)
    before = (strategy.server.actor_vector.copy(), strategy.server.critic_vector.copy())
    actor, critic = initial_vectors(SPEC, 2)
    broken = actor.copy()
    broken[:] = np.nan
    parameters, _ = strategy.aggregate_fit(1, [reply("nan", broken, critic, 1.0)], [RuntimeError("lost")])
    new_actor, new_critic = parameters_to_ndarrays(parameters)
    np.testing.assert_array_equal(new_actor, before[0])
    np.testing.assert_array_equal(new_critic, before[1])
    assert strategy.server.recorder.rows[-1]["clients_used"] == 0


def test_fed_a_averages_only_the_actor(tmp_path):
    strategy = make_strategy(tmp_path, algorithm="fed-a")
    start_critic = strategy.server.critic_vector.copy()
    actor, critic = initial_vectors(SPEC, 3)
    parameters, _ = strategy.aggregate_fit(1, [reply("a", actor, critic, 1.0), reply("b", actor * 3, critic, 5.0)], [])
    new_actor, new_critic = parameters_to_ndarrays(parameters)
    np.testing.assert_allclose(new_actor, 2 * actor, rtol=1e-6)  # FedAvg, equal sizes
    np.testing.assert_array_equal(new_critic, start_critic)


def test_reply_without_metrics_is_dropped(tmp_path):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    proxy, fit_res = reply("x", actor, critic, 1.0)
    fit_res.metrics = {}
    strategy.aggregate_fit(1, [(proxy, fit_res), reply("ok", actor, critic, 1.0)], [])
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == 1 and "policy_value/ok" in row
    assert row["dropped_clients"] == "node-x"


def test_last_round_records_metrics_checkpoint_and_final_outputs_and_evaluate_does_nothing(tmp_path):
    strategy = make_strategy(tmp_path, rounds=1, eval_episodes=1, final_eval_episodes=1)
    actor, critic = initial_vectors(SPEC, 1)
    parameters, _ = strategy.aggregate_fit(1, [reply("a", actor, critic, 1.0)], [])
    assert strategy.evaluate(1, parameters) is None
    assert "server_return" in strategy.server.recorder.rows[-1]
    for name in ("metrics.csv", "summary.json", "policy.npz", "server_return.png", "client_weights.png",
                 "checkpoints/latest.pt"):
        assert (tmp_path / name).is_file(), name
