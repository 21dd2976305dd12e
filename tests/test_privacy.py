"""Client-level DP: the math is Flower's central-DP wrappers' (same inputs, same numbers) except the adaptive rule
for C, which is Andrew et al.'s; epsilon comes from the accountant; DP runs end to end on the batched engine,
Flower's simulation and separate processes."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import torch
from flwr.common import Code, FitRes, Status, ndarrays_to_parameters, parameters_to_ndarrays
from flwr.server.strategy import (
    DifferentialPrivacyServerSideAdaptiveClipping,
    DifferentialPrivacyServerSideFixedClipping,
    FedAvg,
)
from flwr.supercore.differential_privacy import compute_adaptive_noise_params, compute_clip_model_update, compute_stdv
from flwr.supercore.privacy_accounting import (
    GaussianPrivacyEvent,
    NeighboringRelation,
    PrivacyConfig,
    SamplingMethod,
)
from flwr.supercore.privacy_accounting.rdp_accountant import RdpAccountant
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.learner import initial_vectors
from common.algorithm.privacy import (
    clip_update,
    count_noise_std,
    epsilon,
    next_clipping_norm,
    noise_std,
    private_average,
    update_noise_multiplier,
)
from common.runs.config import ConfigError, load_config
from common.runs.engine import run_batched_federations
from common.tasks import get_task
from tests.batched_runs import metrics, start, tiny_config
from tests.cli_runs import check_run_dir, run_fedora

REFERENCE = [np.linspace(-1, 1, 6).astype(np.float32), np.linspace(0, 2, 4).astype(np.float32)]


def client_vectors(count: int, seed: int = 0) -> list[list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        [
            (array + rng.normal(size=array.shape) * rng.choice([0.1, 1.0, 10.0])).astype(np.float32)
            for array in REFERENCE
        ]
        for _ in range(count)
    ]


def fit_results(vectors: list[list[np.ndarray]]) -> list:
    return [(None, FitRes(Status(Code.OK, ""), ndarrays_to_parameters(v), 1, {})) for v in vectors]


def packed(arrays: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([a.astype(np.float64) for a in arrays])


def test_clipping_is_flowers_flatclip_on_the_packed_vectors():
    for vectors in client_vectors(5):
        flowers = [a.copy() for a in vectors]
        compute_clip_model_update(flowers, REFERENCE, 0.7)
        mine, _ = clip_update(packed(vectors) - packed(REFERENCE), 0.7)
        np.testing.assert_allclose(packed(REFERENCE) + mine, packed(flowers), rtol=1e-6, atol=1e-6)


def test_the_average_without_noise_is_flowers_fixed_clipping_wrapper_on_fedavg():
    vectors = client_vectors(4, seed=1)
    wrapper = DifferentialPrivacyServerSideFixedClipping(
        FedAvg(), noise_multiplier=0.0, clipping_norm=0.5, num_sampled_clients=4
    )
    wrapper.current_round_params = [a.copy() for a in REFERENCE]
    flowers, _ = wrapper.aggregate_fit(1, fit_results(vectors), [])
    mean, _ = private_average([packed(v) - packed(REFERENCE) for v in vectors], 0.5, 0.0, 4, np.random.default_rng(0))
    np.testing.assert_allclose(packed(REFERENCE) + mean, packed(parameters_to_ndarrays(flowers)), rtol=1e-5, atol=1e-6)


def test_the_noise_is_flowers_stdv_and_its_adaptive_noise_split():
    assert noise_std(0.8, 1.5, 6) == compute_stdv(0.8, 1.5, 6)
    for z, m, stddev in ((0.5, 20, None), (1.0, 10, 1.0), (0.0, 5, None), (0.0, 5, 0.3)):
        expected_stddev, expected_z = compute_adaptive_noise_params(z, m, stddev)
        assert count_noise_std(z, m, stddev) == expected_stddev
        assert update_noise_multiplier(z, m, stddev) == pytest.approx(expected_z)


def test_adaptive_clipping_moves_c_by_the_unclipped_fraction_as_andrew_et_al_where_flowers_wrapper_moves_it_away():
    vectors = client_vectors(5, seed=2)
    updates = [packed(v) - packed(REFERENCE) for v in vectors]
    norm = float(sorted(np.linalg.norm(u) for u in updates)[1]) * 1.001  # two updates at or below C, three above
    _, unclipped = private_average(updates, norm, 0.0, 5, np.random.default_rng(0))
    assert unclipped == 2
    assert next_clipping_norm(norm, unclipped, 5, 0.5, 0.2) == pytest.approx(norm * math.exp(-0.2 * (2 / 5 - 0.5)))
    wrapper = DifferentialPrivacyServerSideAdaptiveClipping(
        FedAvg(), noise_multiplier=0.0, num_sampled_clients=5, initial_clipping_norm=norm
    )  # no noise on the count
    wrapper.current_round_params = [a.copy() for a in REFERENCE]
    wrapper.aggregate_fit(1, fit_results(vectors), [])
    # Flower 1.42 counts the clipped updates where Andrew et al. count those at or below C, so its C moves the
    # other way (here down, though most updates were clipped). Should this fail, Flower has changed its rule,
    # and its wrapper's C can be the reference again.
    assert wrapper.clipping_norm == pytest.approx(norm * math.exp(-0.2 * (3 / 5 - 0.5)), rel=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    st.floats(min_value=1e-3, max_value=1e3),
    st.floats(min_value=1e-3, max_value=1e3),
    st.sampled_from([0.25, 0.5, 0.75]),
    st.integers(0, 2**32 - 1),
)
def test_adaptive_clipping_settles_at_the_target_quantile_of_the_norms_from_any_start(
    start_norm, scale, quantile, seed
):
    norms = np.random.default_rng(seed).uniform(1.0, 3.0, 40) * scale  # a round's 40 update norms
    clipping_norm = start_norm
    for _ in range(400):
        clipping_norm = next_clipping_norm(clipping_norm, float(np.sum(norms <= clipping_norm)), 40, quantile, 0.2)
    below = np.mean(norms <= clipping_norm)
    assert abs(below - quantile) <= 0.1, (clipping_norm / scale, below)


def test_epsilon_is_the_rdp_accountants_at_half_the_noise_multiplier_under_replace_one():
    flowers = RdpAccountant(
        PrivacyConfig(1e-5, 20, NeighboringRelation.REPLACE_ONE, SamplingMethod.WITHOUT_REPLACEMENT)
    )
    flowers.compose(GaussianPrivacyEvent(noise_multiplier=0.5, sample_size=5, population_size=20), 30)
    assert epsilon(1.0, 30, 20, 5, 1e-5) == pytest.approx(flowers.get_epsilon(1e-5), rel=1e-9)
    spent = [epsilon(z, 30, 20, 20, 1e-5) for z in (0.5, 1.0, 2.0)]
    assert spent[0] > spent[1] > spent[2] > 0 and epsilon(0.0, 30, 20, 20, 1e-5) == math.inf


@pytest.mark.parametrize(
    "settings, message",
    [
        (["dp=fixed"], "field 'weighting' = 'fedora'; expected uniform with dp"),
        (["dp=fixed", "weighting=uniform", "robust_aggregation=median"], "field 'robust_aggregation'"),
        (
            ["dp=adaptive", "weighting=uniform", "dp_noise_multiplier=1.0", "clients_per_round=2"],
            "field 'dp_noise_multiplier' = 1.0; expected below 2 x the clipped-count stddev",
        ),
        (["dp=laplace"], "field 'dp' = 'laplace'"),
    ],
)
def test_a_bad_dp_setting_is_one_error_naming_the_field(settings, message):
    with pytest.raises(ConfigError, match=message):
        load_config("pendulum", settings)


DP = {"dp": "fixed", "weighting": "uniform", "dp_noise_multiplier": 0.5, "dp_clipping_norm": 0.05}


@pytest.mark.slow
def test_dp_end_to_end_on_the_batched_engine_bounds_each_round_and_reports_epsilon(tmp_path):
    plain = start(tiny_config(tmp_path, weighting="uniform"), tmp_path / "plain")
    clipped = start(
        tiny_config(tmp_path, **{**DP, "dp_noise_multiplier": 0.0, "dp_clipping_norm": 0.002}), tmp_path / "clip-only"
    )
    noised = start(tiny_config(tmp_path, **DP), tmp_path / "noised")
    adaptive = start(tiny_config(tmp_path, **{**DP, "dp": "adaptive", "dp_noise_multiplier": 0.1}), tmp_path / "ad")
    run_batched_federations([plain, clipped, noised, adaptive])
    summaries = {
        run.run_dir.name: json.loads((run.run_dir / "summary.json").read_text())
        for run in (plain, clipped, noised, adaptive)
    }
    assert all(s["status"] == "finished" for s in summaries.values())
    assert "dp" not in summaries["plain"] and summaries["clip-only"]["dp"]["epsilon"] is None
    assert summaries["noised"]["dp"] == pytest.approx(
        {**summaries["noised"]["dp"], "epsilon": epsilon(0.5, 3, 3, 2, 1e-5), "delta": 1e-5, "rounds": 3}
    )
    assert math.isfinite(summaries["ad"]["dp"]["epsilon"])
    assert len(json.loads((adaptive.run_dir / "dp.json").read_text())) == 3  # C after each round, for a resume
    assert [row["round"] for row in metrics(clipped.run_dir)] == ["1", "2", "3"]
    # without noise, each round moves the released [pi_fed, Q_fed] by at most C: three rounds, at most 3 C
    moved = torch.load(clipped.run_dir / "checkpoints" / "latest.pt", weights_only=True)
    first_actor, first_critic = initial_vectors(get_task("pendulum").model_spec((16, 16)), clipped.config.seed)
    distance = np.linalg.norm(
        np.concatenate([moved["actor"].numpy() - first_actor, moved["critic"].numpy() - first_critic])
    )
    assert 0 < distance <= 3 * 0.002 * (1 + 1e-3)
    unclipped = torch.load(plain.run_dir / "checkpoints" / "latest.pt", weights_only=True)
    assert np.linalg.norm(unclipped["actor"].numpy() - first_actor) > 3 * 0.002  # so the bound above is clipping's


@pytest.mark.slow
def test_dp_and_an_attacker_run_through_flowers_simulation_and_separate_processes_as_on_the_batched_engine(tmp_path):
    # The noise is added on the server's side of a round (common/runs/server.py), which a simulation and a
    # deployment (--processes: a SuperLink and SuperNodes) share: what differs is only how the replies arrive.
    # One run holds both an attacker's reply (made on the client's side) and DP, since a Flower run costs minutes.
    attack = {"attack": "sign-flip", "attack_clients": "[0]", "attack_policy_value": 50}
    settings = [item for key, value in {**DP, **attack, "rounds": 1}.items() for item in ("--set", f"{key}={value}")]
    runtimes = {
        "simulation": ["--set", "engine=flower"],
        "processes": ["--set", "engine=flower", "--processes"],
        "batched": ["--set", "engine=batched"],
    }
    checkpoints = {}
    for runtime, extra in runtimes.items():
        _, run_dir = run_fedora(tmp_path / runtime, *settings, *extra)
        summary = check_run_dir(run_dir, rounds=1)
        assert summary["dp"]["epsilon"] == pytest.approx(epsilon(0.5, 1, 2, 2, 1e-5)), runtime
        checkpoints[runtime] = torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=True)
        (row,) = csv.DictReader((run_dir / "metrics.csv").open())
        assert float(row["actor_weight/client-000"]) == pytest.approx(0.5)  # J_i and |D_i| left out
        assert float(row["policy_value/client-000"]) == 50.0  # the attacker's inflated J_i reached the server
        assert float(row["policy_value/client-001"]) != 50.0
    for runtime in ("simulation", "processes"):  # the server's noise is seeded by the seed and the round
        for name in ("actor", "critic"):
            difference = (checkpoints[runtime][name] - checkpoints["batched"][name]).abs().max()
            assert difference <= 1e-5, (runtime, name)
