"""``fedora experiment --ray``: a grid on a two-host Ray cluster, one host killed mid-grid.

Ray will not put two nodes of one cluster on 127.0.0.1 (it swaps loopback for the machine's own address), so
the hosts are network namespaces of the test's own (tests/netns_helpers.py), on a bridge of their own; the
output directory is the file system they share."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.netns_helpers import Network, namespaces_unavailable

_unavailable = namespaces_unavailable()
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(_unavailable is not None, reason=f"Ray cluster test skipped: {_unavailable}"),
    pytest.mark.xdist_group("ray-cluster"),
]

HOSTS = {"head": "10.232.0.1", "worker": "10.232.0.2"}
PORT = 6390
RAY = str(Path(sys.executable).parent / "ray")
NODE_START_S = 180  # a node's start on 2 busy cores; Ray gives its raylet 30 s, so a start may be tried again
ROUNDS = 40
GRID = f"""
name: on-ray
base: pendulum
set: {{engine: batched, rounds: {ROUNDS}, eval_every: 10, eval_episodes: 1, final_eval_episodes: 1, local_epochs: 1,
      transitions_per_client: 300, hidden_sizes: [16, 16], batch_size: 64, client_mix: {{expert: 1, random: 1}}}}
grid: {{algorithm: [fedora], seed: [0, 1]}}
"""


def ray_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}


def start_node(network: Network, host: str, arguments: list[str], log: Path) -> subprocess.Popen:
    """``ray start --block`` on ``host``, once it says its node runs (one CPU); started again when Ray's raylet
    missed its 30 s start-up."""
    command = [RAY, "start", "--block", "--disable-usage-stats", "--num-cpus=1", "--num-gpus=0"]
    command += [f"--node-ip-address={HOSTS[host]}", "--object-store-memory=100000000", *arguments]
    for _ in range(3):
        with log.open("w") as out:
            node = subprocess.Popen(
                [*network.exec_prefix(host), *command], stdout=out, stderr=subprocess.STDOUT, env=ray_env()
            )
        deadline = time.monotonic() + NODE_START_S
        while time.monotonic() < deadline and node.poll() is None and "Ray runtime started" not in log.read_text():
            time.sleep(1)
        if node.poll() is None and "Ray runtime started" in log.read_text():
            return node
        network.kill_host(host)
        node.wait(timeout=60)
    raise AssertionError(f"the Ray node on {host} did not start: {log.read_text()[-3000:]}")


@pytest.fixture
def cluster(tmp_path) -> Iterator[Network]:
    """A Ray head and a worker node, each on a host of its own; all of it goes with the namespaces.
    Ray's sockets live under its temp dir, whose path must stay short (107 characters for a socket)."""
    network = Network(HOSTS)
    network.create()
    nodes, temp = [], tempfile.mkdtemp(prefix="ray-")
    try:
        head = ["--head", f"--port={PORT}", "--include-dashboard=false", f"--temp-dir={temp}"]
        nodes.append(start_node(network, "head", head, tmp_path / "head.log"))
        nodes.append(start_node(network, "worker", [f"--address={HOSTS['head']}:{PORT}"], tmp_path / "worker.log"))
        yield network
    finally:
        network.delete()  # every process on both hosts, then the namespaces
        for node in nodes:
            node.wait(timeout=60)
        shutil.rmtree(temp, ignore_errors=True)


def rounds(run_dir: Path) -> list[int]:
    path = run_dir / "metrics.csv"
    return [int(row["round"]) for row in csv.DictReader(path.open())] if path.is_file() else []


def test_a_grid_on_two_ray_hosts_finishes_when_one_host_dies(tmp_path, cluster):
    (tmp_path / "grid.yaml").write_text(GRID)
    out, log = tmp_path / "out", tmp_path / "driver.log"
    command = [sys.executable, "-m", "fedora_server.cli", "experiment", str(tmp_path / "grid.yaml"), "--out", str(out)]
    with log.open("w") as driver_out:
        driver = subprocess.Popen(
            [*cluster.exec_prefix("head"), *command, "--ray", f"{HOSTS['head']}:{PORT}"],
            stdout=driver_out,
            stderr=subprocess.STDOUT,
            env={**ray_env(), "FEDORA_DATA_DIR": str(tmp_path / "data")},
        )
    run_dirs = [out / "runs" / f"fedora__seed{seed}" for seed in (0, 1)]
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not all(rounds(d) for d in run_dirs):  # one run on each host
            assert driver.poll() is None, log.read_text()[-3000:]
            time.sleep(0.5)
        assert all(0 < len(rounds(d)) < ROUNDS for d in run_dirs), log.read_text()[-3000:]
        cluster.kill_host("worker")  # mid-grid: its run's task is retried on the head
        assert driver.wait(timeout=600) == 0, log.read_text()[-3000:]
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    driver_log = log.read_text()
    for run_dir in run_dirs:  # each run resumed from its checkpoint: no round lost, none repeated
        assert rounds(run_dir) == list(range(1, ROUNDS + 1)), driver_log[-3000:]
    assert "2 runs finished, 0 failed" in driver_log, driver_log[-3000:]
    assert "failed because the node it was running on is dead" in driver_log, driver_log[-3000:]
    resumed = [d for d in run_dirs if "resuming" in (d / "logs" / "flower.log").read_text()]
    assert len(resumed) == 1, driver_log[-3000:]
    assert (out / "report.md").is_file()
