"""Flower's simulation started again when Ray's local start times out (Ray gives its raylet a fixed 30 s), and
only then."""

from __future__ import annotations

import io

import pytest

from common.runs.config import load_config
from fedora_server.cli import run as run_cli
from fedora_server.console import RunConsole


def federation_that_fails(times: int, line: str):
    """A stand-in for the launcher: the first ``times`` attempts stream ``line`` and fail, then one finishes."""
    attempts = []

    def federation(config, run_dir, config_file, partition, processes, timeout, console):
        attempts.append(len(attempts) + 1)
        if len(attempts) <= times:
            console(f"ERROR :     An exception occured!! {line}")
            return 0
        (run_dir / "summary.json").write_text("{}")
        return 0

    return federation, attempts


def execute(tmp_path, monkeypatch, times: int, line: str) -> tuple[int, list[int], str]:
    federation, attempts = federation_that_fails(times, line)
    monkeypatch.setattr(run_cli, "run_federation", federation)
    config = load_config(None, ["rounds=1"])
    console = RunConsole(1, tmp_path / "logs" / "flower.log", stream=io.StringIO())
    status = run_cli.execute_run(config, tmp_path, tmp_path / "config.yaml", tmp_path, console, False, 60.0)
    return status, attempts, (tmp_path / "logs" / "flower.log").read_text()


def test_a_simulation_whose_ray_start_timed_out_is_started_again(tmp_path, monkeypatch, capsys):
    status, attempts, log = execute(tmp_path, monkeypatch, 2, run_cli.RAY_START_TIMEOUT + ". This could happen")
    assert status == 0 and attempts == [1, 2, 3]
    assert capsys.readouterr().err.count("Ray's local start timed out") == 2
    assert log.count(run_cli.RAY_START_TIMEOUT) == 2  # every attempt's lines stay in the run's log


@pytest.mark.parametrize(
    ("times", "line", "tries"),
    [(1, "ValueError: a bug in the strategy", 1), (run_cli.RAY_START_ATTEMPTS, run_cli.RAY_START_TIMEOUT, 3)],
    ids=["another failure", "every attempt timed out"],
)
def test_other_failures_and_the_last_attempt_are_not_retried(tmp_path, monkeypatch, capsys, times, line, tries):
    status, attempts, _ = execute(tmp_path, monkeypatch, times, line)
    assert status == 1 and len(attempts) == tries
    assert "the federation failed" in capsys.readouterr().err
