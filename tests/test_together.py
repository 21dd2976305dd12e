"""Runs trained together as one batched computation keep the numbers each has alone."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from common.runs.engine import BatchedRun, run_batched_federation, run_batched_federations, together_key
from common.runs.server import FederatedServer
from tests.batched_runs import assert_same_numbers, metrics, start, tiny_config


@pytest.mark.slow
def test_three_runs_trained_together_equal_each_run_alone(tmp_path):
    configs = [
        tiny_config(tmp_path, seed=0),
        tiny_config(tmp_path, seed=1),
        tiny_config(tmp_path, seed=2, rounds=2, client_mix={"expert": 1, "degraded": 2}),
    ]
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
        np.testing.assert_allclose(
            np.load(alone / "policy.npz")["W0"], np.load(together / "policy.npz")["W0"], rtol=1e-5, atol=1e-6
        )


@pytest.mark.slow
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


class Killed(BaseException):
    """A kill, here: nothing in the engine catches it."""


@pytest.mark.slow
def test_a_group_stopped_after_its_clients_saved_a_round_but_before_its_servers_checkpoint_resumes_exactly(
    tmp_path, monkeypatch
):
    configs = [tiny_config(tmp_path, seed=0), tiny_config(tmp_path, seed=1)]
    reference = [start(config, tmp_path / f"whole-{i}") for i, config in enumerate(configs)]
    run_batched_federations(reference)
    complete_round = FederatedServer.complete_round

    def killed_in_round_2(server, server_round, *args):
        if server_round == 2:
            raise Killed
        return complete_round(server, server_round, *args)

    monkeypatch.setattr(FederatedServer, "complete_round", killed_in_round_2)
    stopped = [start(config, tmp_path / f"stopped-{i}") for i, config in enumerate(configs)]
    with pytest.raises(Killed):
        run_batched_federations(stopped)
    assert all(len(metrics(run.run_dir)) == 1 for run in stopped)  # round 2 trained and saved, not checkpointed
    assert any(stopped[0].run_dir.glob("client-state/*/*.round-2.pt"))
    monkeypatch.setattr(FederatedServer, "complete_round", complete_round)
    run_batched_federations(stopped)
    for whole, resumed in zip(reference, stopped):
        assert_same_numbers(metrics(whole.run_dir), metrics(resumed.run_dir))
        kept = [path.name.split(".")[0] for path in resumed.run_dir.glob("client-state/*/*.pt")]
        assert sorted(kept) == sorted(set(kept))  # every round committed: one state a client


def test_runs_with_different_objectives_are_not_trained_together(tmp_path):
    fedora, fed_a = tiny_config(tmp_path), tiny_config(tmp_path, algorithm="fed-a")
    assert together_key(fedora) == together_key(dataclasses.replace(fedora, seed=5, rounds=9))
    assert together_key(fedora) != together_key(fed_a)
    with pytest.raises(ValueError, match="must share"):
        run_batched_federations(
            [BatchedRun(fedora, tmp_path / "a", tmp_path), BatchedRun(fed_a, tmp_path / "b", tmp_path)]
        )


EXPERIMENT = """
name: together
base: pendulum
set: {rounds: 2, eval_every: 1, eval_episodes: 1, final_eval_episodes: 1, local_epochs: 1,
      transitions_per_client: 300, hidden_sizes: [16, 16], batch_size: 64, client_mix: {expert: 1, degraded: 1},
      parallel_clients: 1}
grid: {algorithm: [fedora, fed-a], seed: [0, 1]}
"""


@pytest.mark.slow
def test_an_experiment_trains_each_cells_seeds_together_with_the_numbers_of_one_after_another(tmp_path):
    file = tmp_path / "together.yaml"
    file.write_text(EXPERIMENT)
    env = {**os.environ, "FEDORA_DATA_DIR": str(tmp_path / "data")}
    outputs = {}
    for mode, extra in (("sequential", []), ("together", ["--together", "4"])):
        done = subprocess.run(
            [sys.executable, "-m", "fedora_server.cli", "experiment", str(file), "--out", str(tmp_path / mode), *extra],
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        outputs[mode] = done.stdout
    # the seeds of each cell share one computation; different algorithms never do
    assert outputs["together"].count("(together with 1 more)") == 4 and "together with" not in outputs["sequential"]
    for run_dir in sorted((tmp_path / "sequential" / "runs").iterdir()):
        assert_same_numbers(metrics(run_dir), metrics(tmp_path / "together" / "runs" / run_dir.name))
    results = json.loads((tmp_path / "together" / "results.json").read_text())
    assert [cell["seeds"] for cell in results["cells"]] == [[0, 1], [0, 1]]
