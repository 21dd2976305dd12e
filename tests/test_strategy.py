"""The strategy's aggregation: bad replies are dropped with a warning, the round completes with the rest."""

from __future__ import annotations

import logging

import numpy as np
from flwr.common import parameters_to_ndarrays

from common.algorithm.aggregation import client_weights, weighted_average
from common.algorithm.learner import initial_vectors
from tests.strategy_rounds import SPEC, make_strategy, reply


def test_aggregation_uses_fedora_weights_and_drops_every_kind_of_bad_reply(tmp_path, caplog):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    good_a = reply("good-a", actor, critic, value=10.0, size=100)
    good_b = reply("good-b", actor + 1, critic + 1, value=20.0, size=300)
    nan_actor = actor.copy()
    nan_actor[0] = np.nan
    inf_critic = critic.copy()
    inf_critic[-1] = np.inf
    bad = [
        reply("nan", nan_actor, critic, 1.0),
        reply("inf", actor, inf_critic, 1.0),
        reply("short", actor[:-3], critic, 1.0),
        reply("fingerprint", actor, critic, 1.0, actor_fp="other/v9"),
        reply("lying-nan-value", actor, critic, float("nan")),
    ]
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
    for name in (
        "metrics.csv",
        "summary.json",
        "policy.npz",
        "server_return.png",
        "client_weights.png",
        "checkpoints/latest.pt",
    ):
        assert (tmp_path / name).is_file(), name
