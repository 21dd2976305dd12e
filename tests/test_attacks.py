"""Attack simulation: what each attacker sends, deterministic per seed (the same through Flower's simulation as
on the batched engine: tests/test_privacy.py, whose Flower run holds an attacker and DP)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.algorithm.report import LocalMetrics, LocalUpdate
from common.runs.attacks import attacked_update, poisoned_vector
from common.runs.config import ConfigError, load_config

FEDERATED = np.linspace(-1, 1, 8).astype(np.float32)
TRAINED = FEDERATED + np.arange(8, dtype=np.float32) / 10


def update() -> LocalUpdate:
    return LocalUpdate(TRAINED.copy(), TRAINED.copy(), LocalMetrics(-3.0, -4.0, 1.0, 4, 0.1, 0.2, 0.3, -0.5))


def test_scale_and_sign_flip_send_the_update_scaled_and_negated():
    rng = np.random.default_rng(0)
    honest = TRAINED - FEDERATED
    np.testing.assert_allclose(
        poisoned_vector("scale", TRAINED, FEDERATED, 7.0, rng) - FEDERATED, 7 * honest, rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        poisoned_vector("sign-flip", TRAINED, FEDERATED, 7.0, rng) - FEDERATED, -honest, rtol=1e-5, atol=1e-6
    )


def test_a_random_update_has_the_honest_norm_and_is_the_same_for_a_seed_and_round():
    config = load_config("pendulum", ["attack=random", "attack_clients=[1]", "seed=3"])
    sent = [attacked_update(config, "client-001", r, update(), FEDERATED, FEDERATED).actor_vector for r in (2, 2, 3)]
    assert np.linalg.norm(sent[0] - FEDERATED) == pytest.approx(np.linalg.norm(TRAINED - FEDERATED), rel=1e-5)
    np.testing.assert_array_equal(sent[0], sent[1])
    assert not np.allclose(sent[0], sent[2])
    assert abs(np.dot(sent[0] - FEDERATED, TRAINED - FEDERATED)) < np.linalg.norm(TRAINED - FEDERATED) ** 2


def test_honest_clients_send_what_they_trained_and_an_inflated_j_goes_with_any_attack():
    config = load_config("pendulum", ["attack=sign-flip", "attack_clients=[0]", "attack_policy_value=1e6"])
    trained = update()
    assert attacked_update(config, "client-001", 1, trained, FEDERATED, FEDERATED) is trained
    liar = attacked_update(config, "client-000", 1, update(), FEDERATED, FEDERATED)
    assert liar.metrics == dataclasses.replace(update().metrics, policy_value=1e6)
    only_j = attacked_update(
        dataclasses.replace(config, attack="none"), "client-000", 1, update(), FEDERATED, FEDERATED
    )
    np.testing.assert_array_equal(only_j.actor_vector, TRAINED)
    assert only_j.metrics.policy_value == 1e6


@pytest.mark.parametrize(
    "settings, message",
    [
        (["attack=flood", "attack_clients=[0]"], "field 'attack' = 'flood'"),
        (["attack=scale", "attack_clients=[0,0]"], "field 'attack_clients'.*distinct client indices between 0 and"),
        (["attack=scale", "attack_clients=[99]"], "field 'attack_clients'"),
        (["attack_clients=[1]"], "no attackers unless attack or attack_policy_value"),
    ],
)
def test_a_bad_attack_is_one_error_naming_the_field(settings, message):
    with pytest.raises(ConfigError, match=message):
        load_config("pendulum", settings)
