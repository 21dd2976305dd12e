"""Real federations with tiny budgets: Flower's simulation runtime, and separate processes on loopback."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml

from common.algorithm.device import has_native_bf16
from common.runs.config import ENGINES
from tests.cli_runs import REPO, TINY, check_run_dir, run_fedora

pytestmark = pytest.mark.slow  # real federations: the simulation, processes, resume


def no_flower_process_left(run_dir: Path, grace_s: float = 30.0) -> None:
    """Nothing this run started may outlive it: no process whose FLWR_HOME is this run's, once ``grace_s``
    has passed (a SuperNode's client worker notices within a second or two that its SuperNode is gone)."""
    marker = f"FLWR_HOME={run_dir / '.flwr'}".encode()
    deadline = time.monotonic() + grace_s
    while True:
        left = [environ.parent.name for environ in Path("/proc").glob("[0-9]*/environ") if holds(environ, marker)]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    assert not left, f"processes {left} outlived the run"


def holds(environ: Path, marker: bytes) -> bool:
    try:
        return marker in environ.read_bytes()
    except (PermissionError, FileNotFoundError, ProcessLookupError):
        return False


@pytest.fixture(scope="module")
def flower_and_batched(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, Path]]:
    """One tiny run through Flower's simulation and the same run on the batched engine: Flower's runs are a
    minute and a half of start-up each on 2 cores, so the tests below share this pair."""
    tmp_path = tmp_path_factory.mktemp("flower-and-batched")
    longer = ["--set", "local_epochs=5"]
    return {engine: run_fedora(tmp_path / engine, *longer, "--set", f"engine={engine}") for engine in ENGINES}


@pytest.mark.xdist_group("flower-and-batched")  # one worker runs the pair once for both tests
def test_simulation_runtime_runs_a_tiny_federation(flower_and_batched):
    process, run_dir = flower_and_batched["flower"]
    summary = check_run_dir(run_dir, rounds=2)
    assert "round   2/2" in process.stdout and "normalized score" in process.stdout
    assert str(run_dir) in process.stdout.splitlines()[-1]
    # the console: one line per evaluated round and the summary; Flower's and Ray's own lines in the log file
    for flower_line in ("configure_fit", "aggregate_fit", "[ROUND", "FutureWarning", "options."):
        assert flower_line not in process.stdout + process.stderr, flower_line
    assert [line for line in process.stdout.splitlines() if line.startswith("round ")] == [
        line for line in process.stdout.splitlines() if line.startswith("round   2/2")
    ]
    assert "configure_fit" in (run_dir / "logs" / "flower.log").read_text()
    assert summary["algorithm"] == "fedora"
    no_flower_process_left(run_dir)


@pytest.mark.xdist_group("flower-and-batched")
def test_the_batched_engine_ends_each_round_with_the_flower_simulations_model(flower_and_batched):
    (_, flower_dir), (_, batched_dir) = flower_and_batched["flower"], flower_and_batched["batched"]
    check_run_dir(batched_dir, rounds=2)
    flower, batched = (torch.load(d / "checkpoints/latest.pt", weights_only=True) for d in (flower_dir, batched_dir))
    for name in ("actor", "critic"):
        assert (flower[name] - batched[name]).abs().max() <= 1e-5, name
    assert flower["actor_fingerprint"] == batched["actor_fingerprint"]
    columns = ("actor_weight/client-000", "policy_value/client-000", "local_decay/client-001")
    tables = [list(csv.DictReader((d / "metrics.csv").open())) for d in (flower_dir, batched_dir)]
    for flower_row, batched_row in zip(*tables, strict=True):  # the weights, J_i and decay of both rounds
        for column in columns:
            assert float(flower_row[column]) == pytest.approx(float(batched_row[column]), rel=1e-5), column


def test_separate_processes_on_loopback_run_the_same_federation(tmp_path):
    process, run_dir = run_fedora(tmp_path, "--processes")
    check_run_dir(run_dir, rounds=2)
    logs = sorted((run_dir / "logs").glob("supernode-*.log"))
    assert len(logs) == 2
    for log in logs:  # each SuperNode's ClientApp processes handed both rounds' fits to its client worker
        assert log.read_text().count(" (in client worker ") == 2, log.read_text()[-3000:]
    state_files = sorted(p.name for p in (run_dir / "client-state").glob("*/*.pt"))  # <state-dir>/<run key>/
    # each client keeps round 2's state and the one a rerun of round 2 would start from
    assert state_files == [f"client-00{i}.round-{r}.pt" for i in (0, 1) for r in (1, 2)]
    no_flower_process_left(run_dir)


def test_a_seed_samples_the_same_clients_every_time(tmp_path):
    # the sampling is the server's, which both engines share (tests/test_scale.py holds Flower's sampled clients
    # equal to the batched engine's); HDAFL here, as in test_flwr_run_takes_experiment_fields_as_run_config_keys
    partial = ["--set", "client_mix={expert: 3, random: 3}", "--set", "clients_per_round=3", "--set", "rounds=3"]
    partial += ["--set", "algorithm=hdafl", "--set", "engine=batched"]
    runs = [run_fedora(tmp_path / name, *partial)[1] for name in ("first", "second")]
    tables = []
    for run_dir in runs:
        rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
        tables.append([{k: v for k, v in row.items() if k not in ("round_wall_s", "elapsed_s")} for row in rows])
    assert all(int(row["clients_used"]) == 3 for row in tables[0])
    assert tables[0] == tables[1]


def test_a_resumed_batched_run_continues_every_client_exactly(tmp_path):
    """Three rounds straight, against two rounds then a resume for the third: the same third round."""
    common = ["--set", "engine=batched", "--set", "client_mix={expert: 2, random: 2}", "--set", "clients_per_round=3"]
    _, straight = run_fedora(tmp_path / "straight", *common, "--set", "rounds=3")
    _, interrupted = run_fedora(tmp_path / "interrupted", *common, "--set", "rounds=2")
    config_file = interrupted / "config.yaml"
    config_file.write_text(config_file.read_text().replace("rounds: 2", "rounds: 3"))
    (interrupted / "summary.json").unlink()  # as if killed after round 2 of 3
    resumed = subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "run", "--resume", str(interrupted)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert f"resuming {interrupted} after round 2" in resumed.stdout

    def third_round(run_dir: Path) -> dict:
        row = list(csv.DictReader((run_dir / "metrics.csv").open()))[2]
        return {k: v for k, v in row.items() if k not in ("round_wall_s", "elapsed_s")}

    assert third_round(straight) == third_round(interrupted)


@pytest.mark.parametrize(
    "algorithm, engine",
    [("centralized", "flower"), ("individual", "flower"), ("centralized", "batched"), ("individual", "batched")],
)
def test_offline_baselines_run_without_federation(tmp_path, algorithm, engine):
    # engine batched trains them on the batched learner, at bf16 where this host computes it natively
    settings = ["--set", f"algorithm={algorithm}", "--set", "rounds=1", "--set", f"engine={engine}"]
    _, run_dir = run_fedora(tmp_path, *settings, "--set", "precision=auto")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["algorithm"] == algorithm and summary["rounds"] == 1
    native = has_native_bf16(torch.device("cpu"))
    recorded = yaml.safe_load((run_dir / "config.yaml").read_text())["precision"]
    assert recorded == ("bf16" if engine == "batched" and native else "fp32")
    assert summary["policies_evaluated"] == (1 if algorithm == "centralized" else 2)


def test_bad_config_gives_one_clear_line(tmp_path):
    process = subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "run", "--set", "roundz=3"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert process.returncode == 2
    assert process.stderr.strip().startswith("fedora: --set: unknown field(s) roundz; valid fields:")
    assert "Traceback" not in process.stderr


def test_hopper_config_runs_a_federation_on_the_committed_policies_data(tmp_path, monkeypatch):
    """configs/hopper-expert-medium.yaml end to end, shrunk: the partition is built on first use from the
    committed Hopper expert and medium policies (Minari level datasets in $MINARI_DATASETS_PATH)."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    process, run_dir = run_fedora(
        tmp_path,
        "hopper-expert-medium",
        "--set",
        "rounds=1",
        "--set",
        "task=hopper",
        "--set",
        "client_mix={expert: 1, medium: 1}",
        "--set",
        "eval_every=1",
        "--set",
        "engine=batched",  # the task's data and evaluation; Flower's path is the tests' above
    )
    summary = check_run_dir(run_dir, rounds=1)
    assert summary["task"] == "hopper" and "normalized score" in process.stdout
    manifest = json.loads((next((tmp_path / "data" / "hopper").glob("*")) / "manifest.json").read_text())
    assert [c["level"] for c in manifest["clients"]] == ["expert", "medium"]
    assert (tmp_path / "minari/fedora/hopper/expert-v0/data/metadata.json").is_file()


def test_flwr_run_takes_experiment_fields_as_run_config_keys(tmp_path):
    """The Flower way: `flwr run <app> --run-config "rounds=2 ..."` against a SuperLink of the test's own."""
    from common.runs.config import load_config
    from common.runs.datasets import ensure_partition
    from fedora_server.launch import (
        ProcessGroup,
        host_settings,
        simulation_config,
        superlink,
        write_connection,
    )

    config = load_config(None, [*TINY, f"data_dir={tmp_path / 'data'}"])
    partition = ensure_partition(config, progress=lambda _: None)
    flwr_home = tmp_path / ".flwr"
    keys = {
        "task": "'pendulum'",
        "algorithm": "'hdafl'",  # the second algorithm's Flower path (the last layer of each actor stays local)
        "rounds": "2",
        "local-epochs": "1",
        "transitions-per-client": "300",
        "client-mix": "'{expert: 1, random: 1}'",
        "hidden-sizes": "'32,32'",
        "batch-size": "64",
        "eval-episodes": "2",
        "final-eval-episodes": "2",
        "data-dir": f"'{tmp_path / 'data'}'",
        "output-dir": f"'{tmp_path / 'runs'}'",
    }
    group = ProcessGroup(tmp_path, env_marker=f"FLWR_HOME={flwr_home}")
    try:
        with superlink(group, flwr_home, simulation=True, host=host_settings(config, partition)) as (federation, _):
            write_connection(federation)
            submit = subprocess.run(
                [
                    str(Path(sys.executable).parent / "flwr"),
                    "run",
                    str(REPO),
                    "fedora",
                    "--run-config",
                    " ".join(f"{k}={v}" for k, v in keys.items()),
                    "--federation-config",
                    " ".join(simulation_config(config.num_clients, 1)),
                ],
                capture_output=True,
                text=True,
                timeout=120,
                env=federation.env,
            )
            assert submit.returncode == 0, submit.stdout[-2000:] + submit.stderr[-2000:]
            deadline = time.monotonic() + 240
            while not list((tmp_path / "runs").glob("*/summary.json")) and time.monotonic() < deadline:
                time.sleep(1)
            (summary_file,) = (tmp_path / "runs").glob("*/summary.json")
            summary = json.loads(summary_file.read_text())
            assert summary["rounds"] == 2 and summary["task"] == "pendulum" and summary["status"] == "finished"
            assert summary["algorithm"] == "hdafl"
            check_run_dir(summary_file.parent, rounds=2)
    finally:
        group.stop_all()
