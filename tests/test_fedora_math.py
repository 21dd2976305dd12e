"""Unit tests of FEDORA's equations: weights, packing, optimistic target, decay rule, actor-loss terms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from common.algorithm.aggregation import (
    cap_weights,
    client_weights,
    weight_entropy,
    weighted_average,
)
from common.algorithm.learner import LocalLearner, ModelSpec, initial_vectors
from common.algorithm.packing import PackingError, check_vector, pack, unpack_into
from common.runs.benchmark import synthetic_dataset
from common.runs.config import ExperimentConfig, local_steps, objective, resolve

SPEC = ModelSpec(obs_dim=4, action_dim=2, max_action=2.0, hidden_sizes=(16, 16))


def make_learner(algorithm: str = "fedora", size: int = 300, **overrides) -> LocalLearner:
    config = resolve(dataclasses.replace(ExperimentConfig(algorithm=algorithm), **overrides))
    return LocalLearner(SPEC, objective(config), synthetic_dataset(size, 4, 2), 3e-4, 3e-4, torch.device("cpu"), seed=0)


# --- server weights ---


def test_weights_are_stable_at_huge_policy_values():
    weights = client_weights([1e6, 1e6 - 1.0, -1e6], [5000, 5000, 5000], temperature=0.1)
    assert np.all(np.isfinite(weights))
    assert weights.sum() == pytest.approx(1.0)
    assert weights[0] / weights[1] == pytest.approx(np.exp(0.1))
    assert weights[2] == 0.0


def test_weights_include_the_dataset_size_factor():
    weights = client_weights([3.0, 3.0], [1000, 3000], temperature=0.1)
    np.testing.assert_allclose(weights, [0.25, 0.75])


def test_weights_match_the_paper_formula():
    values, sizes = np.array([1.0, 2.0, 5.0]), np.array([100, 200, 300])
    expected = sizes * np.exp(0.1 * values) / np.sum(sizes * np.exp(0.1 * values))
    np.testing.assert_allclose(client_weights(values, sizes, 0.1), expected, rtol=1e-12)


def test_zero_temperature_gives_dataset_size_weights_and_equal_sizes_give_uniform():
    np.testing.assert_allclose(client_weights([1.0, 50.0, -9.0], [10, 10, 10], temperature=0.0), [1 / 3] * 3)


def test_large_temperature_concentrates_on_the_best_client():
    weights = client_weights([1.0, 2.0, 1.5], [10, 10, 10], temperature=1e3)
    np.testing.assert_allclose(weights, [0.0, 1.0, 0.0], atol=1e-12)


def test_weight_entropy_is_log_n_when_uniform_and_a_plain_zero_when_one_client_holds_it_all():
    assert weight_entropy(np.full(4, 0.25)) == pytest.approx(np.log(4))
    concentrated = weight_entropy(client_weights([1e4, 1.0, 2.0], [10, 10, 10], temperature=1.0))
    assert concentrated == 0.0 and f"{concentrated:.2f}" == "0.00"  # not -0.0, which prints "-0.00"


def test_baseline_weightings():
    np.testing.assert_allclose(client_weights([9.0, 0.0], [100, 300], 0.1, "dataset-size"), [0.25, 0.75])
    np.testing.assert_allclose(client_weights([9.0, 0.0], [100, 300], 0.1, "uniform"), [0.5, 0.5])
    with pytest.raises(ValueError, match="unknown weighting"):
        client_weights([1.0], [1], 0.1, "median")


def test_weighted_average_of_packed_vectors():
    vectors = [np.array([1.0, 2.0], dtype=np.float32), np.array([3.0, 6.0], dtype=np.float32)]
    np.testing.assert_allclose(weighted_average(vectors, np.array([0.25, 0.75])), [2.5, 5.0])


# --- packing ---


def test_packing_round_trip_is_exact():
    actor = SPEC.actor()
    vector = pack(actor)
    assert vector.dtype == np.float32 and vector.ndim == 1
    other = SPEC.actor()
    unpack_into(other, vector)
    for a, b in zip(actor.state_dict().values(), other.state_dict().values()):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(pack(other), vector)


def test_packing_rejects_wrong_length_and_fingerprint():
    critic = SPEC.critic()
    vector = pack(critic)
    with pytest.raises(PackingError):
        unpack_into(critic, vector[:-1])
    other_spec = dataclasses.replace(SPEC, hidden_sizes=(16, 8))
    assert SPEC.critic_fingerprint() != other_spec.critic_fingerprint()
    assert SPEC.actor_fingerprint() != SPEC.critic_fingerprint()
    reason = check_vector(vector, vector.shape[0], other_spec.critic_fingerprint(), SPEC.critic_fingerprint())
    assert reason is not None and "fingerprint" in reason
    assert check_vector(vector, vector.shape[0], SPEC.critic_fingerprint(), SPEC.critic_fingerprint()) is None
    poisoned = vector.copy()
    poisoned[3] = np.nan
    assert "NaN" in check_vector(poisoned, vector.shape[0], SPEC.critic_fingerprint(), SPEC.critic_fingerprint())


# --- the local update ---


def test_optimistic_target_takes_the_larger_of_local_and_federated_critic():
    learner = make_learner()
    actor, critic = initial_vectors(SPEC, seed=1)
    unpack_into(learner.target_actor, actor)
    unpack_into(learner.target_critic, critic)
    with torch.no_grad():  # make the federated critic clearly more optimistic: shift its output bias
        learner.federated_critic.load_state_dict(learner.target_critic.state_dict())
        learner.federated_critic.layers[-1].bias.add_(10.0)
    batch = learner.data.sample(32, learner.generator)
    _, s, a, r, s2, done = batch
    state = learner.generator.get_state()
    optimistic = learner.critic_target(r, s2, done)
    learner.generator.set_state(state)
    learner.objective = dataclasses.replace(learner.objective, optimistic_critic=False)
    plain = learner.critic_target(r, s2, done)
    gap = (optimistic - plain) / (learner.objective.discount * (1 - done)).clamp(min=1e-6)
    live = done == 0
    torch.testing.assert_close(gap[live], torch.full_like(gap[live], 10.0), rtol=1e-4, atol=1e-3)


def test_critic_target_is_r_plus_discounted_min_of_twins():
    learner = make_learner(algorithm="fed-ac")
    _, s, a, r, s2, done = learner.data.sample(16, learner.generator)
    state = learner.generator.get_state()
    target = learner.critic_target(r, s2, done)
    learner.generator.set_state(state)
    noise = torch.randn(16, 2, generator=learner.generator)
    noise = (noise * 0.2).clamp(-0.5, 0.5) * SPEC.max_action
    next_actions = (learner.target_actor(s2) + noise).clamp(-SPEC.max_action, SPEC.max_action)
    twins = learner.target_critic(s2, next_actions)
    expected = r + 0.99 * (1 - done) * torch.minimum(twins[0], twins[1])
    torch.testing.assert_close(target, expected)


def test_decay_applies_only_when_the_federated_policy_looks_at_least_as_good():
    learner = make_learner()
    actor, critic = initial_vectors(SPEC, seed=0)
    learner.policy_value = lambda actor_, critic_: 1.0 if actor_ is learner.federated_actor else 0.5
    learner.run_round(actor, critic, local_steps=2)
    assert learner.decay == pytest.approx(0.995)
    learner.policy_value = lambda actor_, critic_: 0.0 if actor_ is learner.federated_actor else 0.5
    learner.run_round(actor, critic, local_steps=2)
    assert learner.decay == pytest.approx(0.995)


def test_decay_is_off_for_baselines():
    learner = make_learner(algorithm="fed-ac")
    learner.policy_value = lambda actor_, critic_: 1.0 if actor_ is learner.federated_actor else 0.5
    learner.run_round(*initial_vectors(SPEC, seed=0), local_steps=2)
    assert learner.decay == 1.0


def _actor_loss_terms(learner: LocalLearner):
    _, s, a, *_ = learner.data.sample(64, learner.generator)
    federated = torch.zeros_like(a)
    previous = torch.ones_like(a)
    return s, a, federated, previous


def test_actor_loss_is_decay_times_td3bc_plus_the_two_proximal_terms():
    learner = make_learner(federated_proximal=0.7, previous_proximal=0.3)
    learner.decay = 0.5
    s, a, federated, previous = _actor_loss_terms(learner)
    loss, bc = learner.actor_loss(s, a, federated, previous)
    with torch.no_grad():
        pi = learner.actor(s)
        q = learner.critic.q1(s, pi)
        lam = 2.5 / q.abs().mean()
        expected = (
            0.5 * (-lam * q.mean() + ((pi - a) ** 2).mean())
            + 0.7 * ((pi - federated) ** 2).mean()
            + 0.3 * ((pi - previous) ** 2).mean()
        )
    torch.testing.assert_close(loss.detach(), expected)
    torch.testing.assert_close(bc.detach(), ((pi - a) ** 2).mean())


@pytest.mark.parametrize("term", ["federated_proximal", "previous_proximal"])
def test_each_proximal_term_changes_the_loss_only_when_weighted(term):
    without = make_learner(federated_proximal=0.0, previous_proximal=0.0)
    with_term = make_learner(**{"federated_proximal": 0.0, "previous_proximal": 0.0, term: 1.0})
    s, a, federated, previous = _actor_loss_terms(without)
    base, _ = without.actor_loss(s, a, federated, previous)
    added, _ = with_term.actor_loss(s, a, federated, previous)
    target = federated if term == "federated_proximal" else previous
    with torch.no_grad():
        expected_gap = ((with_term.actor(s) - target) ** 2).mean()
    torch.testing.assert_close((added - base).detach(), expected_gap)


def test_round_trains_k_steps_and_measures_policy_values():
    learner = make_learner(size=600)
    update = learner.run_round(*initial_vectors(SPEC, seed=0), local_steps=10)
    assert update.metrics.local_steps == 10 and learner.total_steps == 10
    assert np.isfinite(update.metrics.policy_value) and np.isfinite(update.metrics.federated_policy_value)
    assert update.actor_vector.shape == pack(learner.actor).shape
    assert learner.has_previous_actor


def test_fed_a_keeps_the_critic_local():
    learner = make_learner(algorithm="fed-a")
    before = pack(learner.critic)
    actor, critic = initial_vectors(SPEC, seed=5)
    learner.run_round(actor, None, local_steps=1)
    assert not np.array_equal(pack(learner.critic), critic)
    assert pack(learner.critic).shape == before.shape


def test_hdafl_federates_the_actor_body_and_keeps_the_output_layer_local():
    learner = make_learner(algorithm="hdafl")
    actor, _ = initial_vectors(SPEC, seed=1)
    learner.run_round(actor, None, local_steps=4)  # round one starts wholly from pi_fed
    head = [p.detach().clone() for p in learner.actor.last_layers(1)[0].parameters()]
    other_actor, _ = initial_vectors(SPEC, seed=2)
    learner.start_actor_from(other_actor)
    federated = SPEC.actor()
    unpack_into(federated, other_actor)
    body, federated_body = learner.actor.net[:-1], federated.net[:-1]
    for mine, theirs in zip(body.parameters(), federated_body.parameters()):
        assert torch.equal(mine, theirs)  # the generic part is pi_fed's
    for mine, kept in zip(learner.actor.last_layers(1)[0].parameters(), head):
        assert torch.equal(mine, kept)  # the client-specific part is still the client's own
    fedora = make_learner()
    fedora.run_round(actor, initial_vectors(SPEC, seed=1)[1], local_steps=1)
    fedora.start_actor_from(other_actor)
    np.testing.assert_array_equal(pack(fedora.actor), other_actor)  # FEDORA takes all of pi_fed


def test_hdafl_preset_and_layer_range():
    config = resolve(ExperimentConfig(algorithm="hdafl"))
    assert config.personal_actor_layers == 1 and not config.federate_critic and config.weighting == "dataset-size"
    assert resolve(ExperimentConfig()).personal_actor_layers == 0
    with pytest.raises(ValueError, match="personal_actor_layers"):
        resolve(ExperimentConfig(algorithm="hdafl", personal_actor_layers=3, hidden_sizes=(8, 8)))


def test_learner_state_round_trips_through_bytes():
    learner = make_learner()
    learner.run_round(*initial_vectors(SPEC, seed=0), local_steps=4)
    learner.decay = 0.9
    restored = make_learner()
    restored.load_state_bytes(learner.state_bytes())
    assert restored.decay == 0.9 and restored.total_steps == 4 and restored.has_previous_actor
    np.testing.assert_array_equal(pack(restored.target_critic), pack(learner.target_critic))
    assert torch.equal(restored.generator.get_state(), learner.generator.get_state())


def test_local_steps_follow_epochs_times_batches():
    config = resolve(ExperimentConfig(local_epochs=20, batch_size=256))
    assert local_steps(config, 5000) == 20 * 19
    assert local_steps(config, 100) == 20


# --- the optional trust guard ---


def test_weight_cap_redistributes_the_excess():
    capped = cap_weights(np.array([0.9, 0.05, 0.05]), cap=0.5)
    np.testing.assert_allclose(capped, [0.5, 0.25, 0.25])
    assert cap_weights(np.array([0.2, 0.8]), cap=1.0).tolist() == [0.2, 0.8]
    np.testing.assert_allclose(cap_weights(np.array([0.7, 0.2, 0.1]), cap=0.2), [1 / 3] * 3)


def test_one_lying_client_among_ten_cannot_exceed_the_cap():
    honest = list(np.random.default_rng(0).normal(50.0, 5.0, size=9))
    claimed = honest + [1e9]
    plain = client_weights(claimed, [5000] * 10, temperature=0.1)
    assert plain[-1] > 0.999  # unguarded FEDORA: the liar takes the federation
    guarded = cap_weights(client_weights(claimed, [5000] * 10, 0.1, guard_band=3.0), cap=0.2)
    assert guarded[-1] <= 0.2 + 1e-12 and guarded.sum() == pytest.approx(1.0)
    assert guarded.max() <= 0.2 + 1e-12
