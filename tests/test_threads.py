"""The batched engine's thread budget: the requested threads, fewer while other processes keep the cores busy."""

from __future__ import annotations

import pytest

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
