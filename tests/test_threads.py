"""The batched engine's thread budget: the requested threads, fewer while other processes keep the cores busy."""

from __future__ import annotations

import pytest
import torch

from common.algorithm import device
from common.algorithm.device import ThreadBudget


def budget_after(requested: int, cores: int, others_busy: float, own_busy: float) -> int:
    """The budget's answer after 10 s in which other processes used ``others_busy`` cores and this one ``own_busy``."""
    clock = iter([100.0, 110.0, 110.0])
    readings = iter([(1000.0, 50.0), (1000.0 + 10 * (others_busy + own_busy), 50.0 + 10 * own_busy)])
    return ThreadBudget(requested, cores, lambda: next(readings), lambda: next(clock)).threads()


@pytest.mark.parametrize(
    "requested, cores, others, own, expected",
    [
        (2, 2, 0.0, 2.0, 2),  # quiet: all requested, however busy this process itself was
        (2, 2, 1.0, 1.0, 1),  # one busy neighbour: its core left to it
        (2, 2, 2.0, 0.0, 1),  # both cores taken: still one thread
        (4, 16, 3.0, 4.0, 4),  # never more than requested
        (8, 8, 2.6, 1.0, 5),  # the neighbours' share, rounded
    ],
)
def test_threads_leave_the_other_processes_their_cores(requested, cores, others, own, expected):
    assert budget_after(requested, cores, others, own) == expected


def test_without_proc_stat_the_budget_is_what_was_requested():
    assert ThreadBudget(3, 8, lambda: None).threads(minimum_window_s=0.0) == 3


def test_the_readings_on_this_host_are_cpu_seconds():
    reading = device._cpu_seconds()
    if reading is None:
        pytest.skip("no /proc/stat")
    busy, own = reading
    assert busy >= 0 and 0 < own <= busy + 1


def test_a_poll_between_steps_waits_for_its_window_and_never_sleeps():
    now = [100.0]
    readings = iter([(1000.0, 50.0), (1010.0, 60.0)])  # 10 s on which this process alone kept one core busy
    budget = ThreadBudget(2, 2, lambda: next(readings), lambda: now[0])
    now[0] = 100.5
    assert budget.poll(minimum_window_s=1.0) is None  # too soon: keep the threads, read nothing
    now[0] = 110.0
    assert budget.poll(minimum_window_s=1.0) == 2
    assert ThreadBudget(3, 8, lambda: None).poll(minimum_window_s=0.0) is None  # no /proc/stat: keep them


def test_a_round_that_starts_just_after_a_poll_keeps_its_answer_without_waiting(monkeypatch):
    now = [100.0]
    readings = iter([(1000.0, 50.0), (1020.0, 60.0)])  # 10 s on which another process kept one core busy
    budget = ThreadBudget(2, 2, lambda: next(readings), lambda: now[0])
    now[0] = 110.0
    assert budget.poll(minimum_window_s=1.0) == 1
    monkeypatch.setattr(device.time, "sleep", lambda seconds: pytest.fail(f"slept {seconds} s"))
    now[0] = 110.05
    assert budget.threads(minimum_window_s=0.2) == 1  # the poll's answer; no reading left to take


def test_a_batched_round_applies_the_threads_its_poll_returns():
    from common.algorithm.batched import THREAD_POLL_STEPS, BatchedLearner
    from common.algorithm.learner import ModelSpec, initial_vectors
    from common.runs.benchmark import synthetic_dataset
    from common.runs.config import ExperimentConfig, objective, resolve

    spec = ModelSpec(obs_dim=3, action_dim=1, max_action=1.0, hidden_sizes=(8, 8))
    polls: list[int] = []

    def poll() -> int:
        polls.append(torch.get_num_threads())
        return 1

    learner = BatchedLearner(
        spec,
        objective(resolve(ExperimentConfig(algorithm="fedora", batch_size=16))),
        [synthetic_dataset(64, 3, 1, seed=0)],
        3e-4,
        3e-4,
        torch.device("cpu"),
        [0],
        thread_poll=poll,
    )
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        learner.run_round(*initial_vectors(spec, seed=0), [3 * THREAD_POLL_STEPS])
        assert polls == [2, 1, 1] and torch.get_num_threads() == 1  # asked at steps 0, 10 and 20; obeyed
    finally:
        torch.set_num_threads(before)
