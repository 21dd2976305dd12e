"""The batched learner is the same algorithm as C single learners: same vectors, J_i and decay decisions."""

from __future__ import annotations

import dataclasses
import json
import platform

import numpy as np
import pytest
import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.device import subnormals_flushed
from common.algorithm.learner import LocalLearner, ModelSpec, initial_vectors
from common.runs.baselines import OfflineLearners
from common.runs.benchmark import synthetic_dataset
from common.runs.config import ExperimentConfig, objective, resolve

SPEC = ModelSpec(obs_dim=5, action_dim=2, max_action=1.0, hidden_sizes=(32, 32))
SIZES = (300, 520, 260)  # different |D_i|: different K, and a different policy-delay phase after round 1
SEEDS = (11, 22, 33)
TOLERANCE = 1e-5


DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA"))]


def learners(algorithm: str, precision: str = "fp32", device: str = "cpu"):
    config = resolve(ExperimentConfig(algorithm=algorithm, batch_size=64, decay_rate=0.9))
    datasets = [synthetic_dataset(size, SPEC.obs_dim, SPEC.action_dim, seed=i) for i, size in enumerate(SIZES)]
    singles = [
        LocalLearner(SPEC, objective(config), d, 3e-4, 3e-4, torch.device(device), seed)
        for d, seed in zip(datasets, SEEDS)
    ]
    batched = BatchedLearner(
        SPEC, objective(config), datasets, 3e-4, 3e-4, torch.device(device), SEEDS, precision=precision
    )
    return config, singles, batched


def steps_for(config: ExperimentConfig) -> list[int]:
    return [max(1, size // config.batch_size) * 3 + client for client, size in enumerate(SIZES)]  # odd and even K


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("algorithm", ["fedora", "fed-a", "fed-ac-prox", "hdafl"])
def test_three_batched_clients_end_each_round_as_three_single_learners(algorithm, device):
    torch.manual_seed(0)
    config, singles, batched = learners(algorithm, device=device)
    actor, critic = initial_vectors(SPEC, seed=5)
    for _ in range(3):
        federated_critic = critic if config.federate_critic else None
        expected = [learner.run_round(actor, federated_critic, k) for learner, k in zip(singles, steps_for(config))]
        got = batched.run_round(actor, federated_critic, steps_for(config))
        for single, mine in zip(expected, got):
            assert np.abs(single.actor_vector - mine.actor_vector).max() <= TOLERANCE
            assert np.abs(single.critic_vector - mine.critic_vector).max() <= TOLERANCE
            assert mine.metrics.local_steps == single.metrics.local_steps
            assert mine.metrics.local_decay == single.metrics.local_decay  # the same decay decisions
            for name in ("policy_value", "federated_policy_value", "critic_loss", "actor_loss", "bc_loss"):
                assert getattr(mine.metrics, name) == pytest.approx(getattr(single.metrics, name), rel=1e-4, abs=1e-5)
        # the next round starts from the federation's average, as a server would send it
        actor = np.mean([u.actor_vector for u in expected], axis=0).astype(np.float32)
        critic = np.mean([u.critic_vector for u in expected], axis=0).astype(np.float32)
    assert [s.total_steps for s in singles] == batched.total_steps


@pytest.mark.parametrize("algorithm", ["centralized", "individual"])
def test_an_offline_baseline_trains_the_same_policies_on_the_batched_learner(algorithm):
    datasets = {
        f"client_{i}": synthetic_dataset(size, SPEC.obs_dim, SPEC.action_dim, seed=i) for i, size in enumerate(SIZES)
    }
    config = resolve(ExperimentConfig(algorithm=algorithm, batch_size=64))
    single = OfflineLearners(config, SPEC, datasets)
    batched = OfflineLearners(dataclasses.replace(config, engine="batched"), SPEC, datasets)
    assert single.batched is None and batched.batched is not None
    for steps in (7, 10):  # an odd count: the policy delay's phase carries into the next round
        single.train(steps)
        batched.train(steps)
    singles, batcheds = single.actors(), batched.actors()
    assert list(singles) == list(batcheds) == list(datasets)
    for name, actor in singles.items():
        for mine, theirs in zip(batcheds[name].parameters(), actor.parameters()):
            assert (mine - theirs).abs().max() <= TOLERANCE
    for mine, theirs in zip(batched.best_actor().parameters(), single.best_actor().parameters()):
        assert (mine - theirs).abs().max() <= TOLERANCE  # the same policy exported


def test_a_batched_clients_state_continues_in_a_single_learner_and_back():
    config, singles, batched = learners("fedora")
    actor, critic = initial_vectors(SPEC, seed=5)
    steps = steps_for(config)
    batched.run_round(actor, critic, steps)
    for single, state in zip(singles, batched.state_dicts()):
        single.load_state_dict(state)
    expected = [learner.run_round(actor, critic, k) for learner, k in zip(singles, steps)]
    datasets = [synthetic_dataset(size, SPEC.obs_dim, SPEC.action_dim, seed=i) for i, size in enumerate(SIZES)]
    again = BatchedLearner(
        SPEC, objective(config), datasets, 3e-4, 3e-4, torch.device("cpu"), SEEDS, states=batched.state_dicts()
    )
    got = again.run_round(actor, critic, steps)
    for single, mine in zip(expected, got):
        assert np.abs(single.actor_vector - mine.actor_vector).max() <= TOLERANCE
        assert np.abs(single.critic_vector - mine.critic_vector).max() <= TOLERANCE


def test_bf16_stays_close_and_keeps_float32_state():
    config, _, batched = learners("fedora", precision="bf16")
    _, _, reference = learners("fedora")
    actor, critic = initial_vectors(SPEC, seed=5)
    got = batched.run_round(actor, critic, steps_for(config))
    expected = reference.run_round(actor, critic, steps_for(config))
    assert all(t.dtype == torch.float32 for t in batched.actor.parameters() + batched.critic.parameters())
    for mine, fp32 in zip(got, expected):
        assert np.all(np.isfinite(mine.actor_vector)) and np.abs(mine.actor_vector - fp32.actor_vector).max() < 0.05


def test_subnormals_compute_as_zero_while_training_and_as_ieee_after():
    subnormal = torch.tensor([1e-39, 1.0])
    with subnormals_flushed() as took:
        if not took:
            pytest.skip("this CPU or torch build cannot flush subnormals")
        assert (subnormal * 1.0).tolist() == [0.0, 1.0]
        assert np.float32(1e-39) * np.float32(1.0) == 0  # numpy shares the CPU's mode: hence only while training
    assert (subnormal * 1.0)[0] != 0 and np.float32(1e-39) * np.float32(1.0) != 0


def test_bench_json_is_the_last_line_and_names_the_machine(capsys):
    from fedora_server.cli import main as fedora_main  # here: the GPU check runs this module without Flower

    assert (
        fedora_main(
            [
                "bench",
                "--clients",
                "2",
                "--engine",
                "batched",
                "--steps",
                "3",
                "--warmup",
                "2",
                "--threads",
                "1",
                "--json",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert {
        "client_steps_per_s",
        "clients",
        "precision",
        "device",
        "threads",
        "engine",
        "processor",
        "native_bf16",
        "freed_memory_retained",
        "denormals_flushed",
    } <= set(result)
    assert result["freed_memory_retained"] is (platform.libc_ver()[0] == "glibc")
    assert isinstance(result["denormals_flushed"], bool)
    assert result["clients"] == 2 and result["engine"] == "batched" and result["threads"] == 1
    assert result["client_steps_per_s"] > 0 and result["processor"] in lines[0]
