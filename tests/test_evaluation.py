"""An evaluated return depends only on the policy and the seed, not on how many threads the run had."""

from __future__ import annotations

import pytest
import torch

from common.algorithm.learner import ModelSpec
from common.runs.evaluation import evaluate_actor
from common.tasks import get_task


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


def test_a_policy_returns_the_same_whatever_threads_the_run_had(two_threads):
    torch.manual_seed(0)
    actor = ModelSpec(obs_dim=3, action_dim=1, max_action=2.0, hidden_sizes=(256, 256)).actor()
    at_two = evaluate_actor(get_task("pendulum"), actor, episodes=10, seed=7)
    torch.set_num_threads(1)
    at_one = evaluate_actor(get_task("pendulum"), actor, episodes=10, seed=7)
    assert at_two.mean_return == at_one.mean_return  # bit for bit: -1511.10869524 against -1511.10869679 before
