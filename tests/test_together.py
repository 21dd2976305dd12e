"""Runs trained together as one batched computation keep the numbers each has alone."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from common.runs.config import load_config
from common.runs.datasets import ensure_partition
from common.runs.engine import BatchedRun, run_batched_federation, run_batched_federations, together_key
from common.runs.recorder import write_resolved_config

TINY = {"rounds": 3, "eval_every": 1, "eval_episodes": 1, "final_eval_episodes": 1, "local_epochs": 1,
        "transitions_per_client": 300, "hidden_sizes": [16, 16], "batch_size": 64, "engine": "batched",
        "client_mix": {"expert": 2, "degraded": 1}, "clients_per_round": 2}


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


def test_three_runs_trained_together_equal_each_run_alone(tmp_path):
    configs = [tiny_config(tmp_path, seed=0), tiny_config(tmp_path, seed=1),
               tiny_config(tmp_path, seed=2, rounds=2, client_mix={"expert": 1, "degraded": 2})]
    for index, config in enumerate(configs):
        run = start(config, tmp_path / f"alone-{index}")
        run_batched_federation(run.config, run.run_dir, run.partition, progress=lambda _: None)
    run_batched_federations([start(config, tmp_path / f"together-{index}") for index, config in enumerate(configs)])
    for index, config in enumerate(configs):
        alone, together = tmp_path / f"alone-{index}", tmp_path / f"together-{index}"
        assert len(metrics(together)) == config.rounds
        assert_same_numbers(metrics(alone), metrics(together))
        summaries = [json.loads((d / "summary.json").read_text()) for d in (alone, together)]
        assert summaries[0]["status"] == summaries[1]["status"] == "finished"
        assert summaries[0]["final_return"] == pytest.approx(summaries[1]["final_return"], rel=1e-5)
        np.testing.assert_allclose(np.load(alone / "policy.npz")["W0"],
                                   np.load(together / "policy.npz")["W0"], rtol=1e-5, atol=1e-6)


def test_a_group_resumes_each_run_from_its_own_checkpoint(tmp_path):
    configs = [tiny_config(tmp_path, seed=0), tiny_config(tmp_path, seed=1)]
    reference = [start(config, tmp_path / f"whole-{i}") for i, config in enumerate(configs)]
    run_batched_federations(reference)
    shorter = [start(dataclasses.replace(config, rounds=1), tmp_path / f"cut-{i}") for i, config in enumerate(configs)]
    run_batched_federations(shorter)  # as if the group had been stopped after round 1
    resumed = [start(config, run.run_dir) for config, run in zip(configs, shorter)]
    run_batched_federations(resumed)
    for whole, cut in zip(reference, resumed):
        assert_same_numbers(metrics(whole.run_dir), metrics(cut.run_dir))


def test_runs_with_different_objectives_are_not_trained_together(tmp_path):
    fedora, fed_a = tiny_config(tmp_path), tiny_config(tmp_path, algorithm="fed-a")
    assert together_key(fedora) == together_key(dataclasses.replace(fedora, seed=5, rounds=9))
    assert together_key(fedora) != together_key(fed_a)
    with pytest.raises(ValueError, match="must share"):
        run_batched_federations([BatchedRun(fedora, tmp_path / "a", tmp_path), BatchedRun(fed_a, tmp_path / "b",
                                                                                           tmp_path)])
