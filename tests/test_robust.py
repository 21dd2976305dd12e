"""Robust aggregation composed with FEDORA's weights: Flower's FedMedian and FedTrimmedAvg math on equal weights,
the bounds each rule promises for any weights, and every attack against every defence on tiny real runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from flwr.server.strategy.aggregate import aggregate_median, aggregate_trimmed_avg
from flwr.supercore.differential_privacy import clip_inputs_inplace
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.robust import clip_to_median_norm, robust_average
from common.runs.config import ConfigError, load_config
from common.runs.datasets import ensure_partition
from common.runs.engine import BatchedRun, run_batched_federations
from common.runs.recorder import write_resolved_config
from common.runs.server import FederatedServer

sizes = st.tuples(st.integers(1, 9), st.integers(1, 6), st.integers(0, 2**31 - 1))


def replies(count: int, length: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.normal(size=length).astype(np.float32) * rng.choice([1e-3, 1.0, 1e3]) for _ in range(count)]


@settings(max_examples=60, deadline=None)
@given(sizes)
def test_median_with_equal_weights_is_flowers_fedmedian(shape):
    vectors = replies(*shape)
    mine = robust_average(vectors, np.full(len(vectors), 1 / len(vectors)), vectors[0], "median")
    (flowers,) = aggregate_median([([v], 1) for v in vectors])
    np.testing.assert_allclose(mine, flowers, rtol=1e-6, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(sizes, st.sampled_from([0.0, 0.1, 0.2, 0.25, 0.34, 0.49]))
def test_trimmed_mean_with_equal_weights_is_flowers_fedtrimmedavg(shape, fraction):
    vectors = replies(*shape)
    mine = robust_average(
        vectors, np.full(len(vectors), 1 / len(vectors)), vectors[0], "trimmed-mean", trim_fraction=fraction
    )
    (flowers,) = aggregate_trimmed_avg([([v], 1) for v in vectors], fraction)
    np.testing.assert_allclose(mine, flowers, rtol=1e-5, atol=1e-5)


def test_norm_clip_clips_each_update_as_flowers_flatclip_at_the_median_norm():
    updates = np.stack(replies(5, 7, 3)).astype(np.float64)
    bound = 2.0 * float(np.median(np.linalg.norm(updates, axis=1)))
    for mine, update in zip(clip_to_median_norm(updates, 2.0), updates):
        flowers = [update.copy()]
        clip_inputs_inplace(flowers, bound)
        np.testing.assert_allclose(mine, flowers[0], rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.integers(4, 9), st.integers(0, 2**31 - 1), st.sampled_from(["trimmed-mean", "median"]))
def test_liars_within_the_cut_leave_every_coordinate_in_the_honest_range_whatever_their_weight(count, seed, rule):
    cut = int(0.34 * count) if rule == "trimmed-mean" else (count - 1) // 2
    if cut == 0:
        return
    honest = replies(count - cut, 5, seed)
    liars = [np.full(5, sign * 1e6, dtype=np.float32) for sign in ((-1) ** np.arange(cut))]
    weights = np.array([1e-9] * len(honest) + [1.0] * cut)  # the liars bought nearly all the weight
    result = robust_average(honest + liars, weights / weights.sum(), honest[0], rule, trim_fraction=0.34)
    stacked = np.stack(honest)
    assert np.all(result >= stacked.min(axis=0) - 1e-4) and np.all(result <= stacked.max(axis=0) + 1e-4)


def test_norm_clip_bounds_the_move_of_the_federated_vector_whatever_the_weights():
    reference = np.zeros(6, dtype=np.float32)
    vectors = replies(5, 6, 11) + [np.full(6, 1e6, dtype=np.float32)]
    weights = np.array([0.0] * 5 + [1.0])
    moved = robust_average(vectors, weights, reference, "norm-clip", multiple=2.0)
    assert np.linalg.norm(moved) <= 2.0 * np.median(np.linalg.norm(np.stack(vectors), axis=1)) * (1 + 1e-6)


@pytest.mark.parametrize(
    "setting, message",
    [
        ("robust_aggregation=mean", "field 'robust_aggregation' = 'mean'"),
        ("trim_fraction=0.5", "field 'trim_fraction' = 0.5; expected in \\[0, 0.5\\)"),
        ("norm_clip_multiple=0", "field 'norm_clip_multiple' = 0.0; expected > 0"),
    ],
)
def test_a_bad_robust_setting_is_one_error_naming_the_field(setting, message):
    with pytest.raises(ConfigError, match=message):
        load_config("pendulum", [setting])


# --- every attack against every defence, on tiny real runs of the batched engine ---

TINY = {
    "rounds": 2,
    "eval_every": 2,
    "eval_episodes": 1,
    "final_eval_episodes": 1,
    "local_epochs": 1,
    "transitions_per_client": 300,
    "hidden_sizes": [16, 16],
    "batch_size": 64,
    "engine": "batched",
    "client_mix": {"expert": 3, "degraded": 2},
    "attack_clients": [0],
    "attack_scale": 50.0,
}
ATTACKS = {
    "scale": {"attack": "scale"},
    "sign-flip": {"attack": "sign-flip"},
    "random": {"attack": "random"},
    "inflated-j": {"attack_policy_value": 1e4},
    "scale+inflated-j": {"attack": "scale", "attack_policy_value": 1e4},
}
DEFENCES = ("none", "norm-clip", "trimmed-mean", "median")


@pytest.fixture(scope="module")
def rounds_seen(tmp_path_factory):
    """Every (attack, defence) run trained as one batched group; what each server's aggregate saw and made."""
    tmp_path = tmp_path_factory.mktemp("attacks")
    seen: list[dict] = []
    original = FederatedServer.aggregate

    def observed(self, reports, failures, server_round=0):
        before = self.actor_vector.copy(), self.critic_vector.copy()
        result = original(self, reports, failures, server_round)
        seen.append(
            {
                "config": self.config,
                "before": before,
                "reports": reports,
                "result": result,
                "after": (self.actor_vector.copy(), self.critic_vector.copy()),
            }
        )
        return result

    runs = []
    for attack, settings_ in ATTACKS.items():
        for defence in DEFENCES:
            config = load_config(
                "pendulum",
                settings={
                    **TINY,
                    **settings_,
                    "robust_aggregation": defence,
                    "name": f"{attack}-{defence}",
                    "data_dir": str(tmp_path),
                },
            )
            run_dir = tmp_path / f"{attack}-{defence}"
            write_resolved_config(run_dir, config)
            runs.append(
                BatchedRun(config, run_dir, ensure_partition(config, progress=lambda _: None), progress=lambda _: None)
            )
    FederatedServer.aggregate = observed
    try:
        run_batched_federations(runs)
    finally:
        FederatedServer.aggregate = original
    return runs, seen


def honest_and_attacker(record: dict, index: int) -> tuple[np.ndarray, np.ndarray]:
    vectors = {r.name: (r.update.actor_vector, r.update.critic_vector)[index] for r in record["reports"]}
    return np.stack([v for name, v in vectors.items() if name != "client-000"]), vectors["client-000"]


def test_every_attack_against_every_defence_finishes_with_weights_summing_to_one(rounds_seen):
    runs, seen = rounds_seen
    for run in runs:
        assert json.loads((run.run_dir / "summary.json").read_text())["status"] == "finished", run.run_dir
    assert len(seen) == len(runs) * TINY["rounds"]
    for record in seen:
        assert len(record["result"].clients) == 5
        assert record["result"].actor_weights.sum() == pytest.approx(1.0)
        assert record["result"].critic_weights.sum() == pytest.approx(1.0)


def test_an_inflated_policy_value_buys_the_attacker_the_weight(rounds_seen):
    for record in rounds_seen[1]:
        if record["config"].attack_policy_value is not None:
            names = [r.name for r in record["result"].clients]
            assert record["result"].actor_weights[names.index("client-000")] > 0.999


def test_each_defence_bounds_the_attackers_pull_as_it_promises(rounds_seen):
    for record in rounds_seen[1]:
        config = record["config"]
        for index in (0, 1):  # actor, critic
            honest, attacker = honest_and_attacker(record, index)
            before, after = record["before"][index], record["after"][index]
            if config.robust_aggregation in ("trimmed-mean", "median"):  # one liar of 5, cut >= 1
                assert np.all(after >= honest.min(axis=0) - 1e-5) and np.all(after <= honest.max(axis=0) + 1e-5)
            elif config.robust_aggregation == "norm-clip":
                norms = np.linalg.norm(np.vstack([honest, attacker[None]]) - before, axis=1)
                assert np.linalg.norm(after - before) <= config.norm_clip_multiple * np.median(norms) * (1 + 1e-5)


def test_without_a_defence_the_scaled_and_weighted_attacker_drags_the_model_out_of_the_honest_range(rounds_seen):
    for record in rounds_seen[1]:
        config = record["config"]
        if config.robust_aggregation == "none" and config.attack == "scale" and config.attack_policy_value:
            honest, _ = honest_and_attacker(record, 0)
            outside = (record["after"][0] < honest.min(axis=0)) | (record["after"][0] > honest.max(axis=0))
            assert outside.mean() > 0.5
