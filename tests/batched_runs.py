"""Tiny runs on the batched engine, in this process: configs, their start and their metrics."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from common.runs.config import load_config
from common.runs.datasets import ensure_partition
from common.runs.engine import BatchedRun
from common.runs.recorder import write_resolved_config

TINY = {
    "rounds": 3,
    "eval_every": 1,
    "eval_episodes": 1,
    "final_eval_episodes": 1,
    "local_epochs": 1,
    "transitions_per_client": 300,
    "hidden_sizes": [16, 16],
    "batch_size": 64,
    "engine": "batched",
    "precision": "fp32",  # alone and together compare to float rounding
    "client_mix": {"expert": 2, "degraded": 1},
    "clients_per_round": 2,
}


def tiny_config(tmp_path: Path, **settings):
    return load_config("pendulum", settings={**TINY, "data_dir": str(tmp_path / "data"), **settings})


def start(config, run_dir: Path) -> BatchedRun:
    write_resolved_config(run_dir, config)
    return BatchedRun(config, run_dir, ensure_partition(config, progress=lambda _: None), progress=lambda _: None)


def metrics(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "metrics.csv").open() as stream:
        return list(csv.DictReader(stream))


def assert_same_numbers(alone: list[dict[str, str]], together: list[dict[str, str]]) -> None:
    assert [row.keys() for row in alone] == [row.keys() for row in together]
    for mine, theirs in zip(alone, together):
        for key, value in mine.items():
            if key in ("round_wall_s", "elapsed_s"):
                continue
            try:
                a, b = float(value), float(theirs[key])
            except ValueError:
                assert value == theirs[key], key
                continue
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-5, abs=1e-5), key
