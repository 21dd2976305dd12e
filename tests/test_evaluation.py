"""An evaluated return depends only on the policy and the seed, not on how many threads the run had."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from common.algorithm.learner import ModelSpec
from common.runs.evaluation import evaluate_actor
from common.seeds import evaluation_seed
from common.tasks import get_task

ROOT = Path(__file__).resolve().parents[1]
# FEDORA seed 0 of the ablation after round 150; the run evaluated it at 1 thread, fig1-hopper-300's at 2
HOPPER_POLICY = ROOT / "results/fig7-ablations-reduced/runs/_decay_fedora___seed0/policy.npz"


class ThreadsSeen(torch.nn.Module):
    """An actor that notes the thread count of every call."""

    def __init__(self, actor: torch.nn.Module) -> None:
        super().__init__()
        self.actor, self.threads = actor, set[int]()

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        self.threads.add(torch.get_num_threads())
        return self.actor(observations)


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_an_evaluation_computes_on_one_thread_and_gives_the_threads_back(two_threads):
    task = get_task("pendulum")
    actor = ThreadsSeen(ModelSpec(obs_dim=3, action_dim=1, max_action=2.0, hidden_sizes=(16, 16)).actor())
    evaluate_actor(task, actor, episodes=2, seed=0)
    assert actor.threads == {1}
    assert torch.get_num_threads() == 2


def committed_hopper_actor() -> torch.nn.Module:
    weights = np.load(HOPPER_POLICY)
    actor = ModelSpec(
        obs_dim=11, action_dim=3, max_action=float(weights["max_action"]), hidden_sizes=(256, 256)
    ).actor()
    layers = [module for module in actor.net if isinstance(module, torch.nn.Linear)]
    with torch.no_grad():
        for index, layer in enumerate(layers):
            layer.weight.copy_(torch.from_numpy(weights[f"W{index}"].T))
            layer.bias.copy_(torch.from_numpy(weights[f"b{index}"]))
    return actor


def test_a_hopper_policy_returns_the_same_whatever_threads_the_run_had(two_threads):
    actor, seed = committed_hopper_actor(), evaluation_seed(0, 150)
    at_two = evaluate_actor(get_task("hopper"), actor, episodes=10, seed=seed)
    torch.set_num_threads(1)
    at_one = evaluate_actor(get_task("hopper"), actor, episodes=10, seed=seed)
    assert at_two.mean_return == at_one.mean_return  # bit for bit: 2292.94 against 2293.17 before
