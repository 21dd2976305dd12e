"""Faults on loopback, with real processes: a SuperNode killed mid-run and restarted, the server killed and resumed."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch

from common.runs.client_state import ClientStateFiles
from common.runs.config import load_config
from common.runs.datasets import ensure_partition
from common.runs.recorder import write_resolved_config
from fedora_server.launch import (
    ProcessGroup,
    descendants,
    flower_env,
    flwr_run_command,
    marked_processes,
    node_config_for,
    start_supernode,
    superlink,
    write_connection,
    write_flower_app,
)

REPO = Path(__file__).resolve().parent.parent
DEADLINE_S = 480
# One worker for these and the compose smoke test, never side by side: beside the Docker build the SuperNodes'
# ClientApps lost their task tokens ("Runtime task-token authentication failed") and no client replied.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("heavy")]


def tiny_config(tmp_path: Path, rounds: int, clients: int = 3):
    return load_config(
        None,
        [
            "task=pendulum",
            f"rounds={rounds}",
            "local_epochs=1",
            "transitions_per_client=300",
            f"client_mix={{expert: {clients - 1}, random: 1}}",
            "hidden_sizes=32,32",
            "batch_size=64",
            "eval_episodes=1",
            "final_eval_episodes=1",
            # A tiny round takes seconds, but under the suite's load a round's fits took over 120 s (the messages then
            # expire and the round loses every client); a dead client is dropped by its missed heartbeats sooner.
            "round_timeout_s=300",
            f"data_dir={tmp_path / 'data'}",
            f"output_dir={tmp_path / 'runs'}",
        ],
    )


def metrics(run_dir: Path) -> list[dict]:
    path = run_dir / "metrics.csv"
    return list(csv.DictReader(path.open())) if path.is_file() else []


def wait_until(condition, timeout_s: float, what: str, logs: Path | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}" + log_tails(logs))


def log_tails(log_dir: Path | None, lines: int = 15) -> str:
    """The end of every process log and metrics.csv in ``log_dir``: what a timed-out wait needs to be diagnosed."""
    if log_dir is None:
        return ""
    paths = [p for p in [*sorted(log_dir.glob("*.log")), log_dir / "metrics.csv"] if p.is_file()]
    tails = [f"--- {p.name}\n" + "\n".join(p.read_text(errors="replace").splitlines()[-lines:]) for p in paths]
    return "\n" + "\n".join(tails)


def client_with_state(state_dir: Path, num_clients: int) -> int | None:
    """The first client whose state is on disk, i.e. one that has finished a round."""
    for i in range(num_clients):
        if any(state_dir.glob(f"*/client-{i:03d}.round-*.pt")):
            return i
    return None


def newest_state(directory: Path, name: str) -> dict:
    rounds = ClientStateFiles(directory, name).saved_rounds()
    return torch.load(rounds[max(rounds)], weights_only=True)


def test_a_killed_supernode_is_dropped_and_rejoins_with_its_own_state(tmp_path):
    config = tiny_config(tmp_path, rounds=6)
    partition = ensure_partition(config, progress=lambda _: None)
    run_dir = tmp_path / "run"
    config_file = write_resolved_config(run_dir, config)
    state_dir = run_dir / "client-state"
    group = ProcessGroup(run_dir)
    try:
        with superlink(group, run_dir / ".flwr", simulation=False) as (federation, _):
            write_connection(federation)
            nodes = [
                start_supernode(group, federation, i, node_config_for(config, partition, i, state_dir))
                for i in range(config.num_clients)
            ]
            app = write_flower_app(federation.flwr_home)
            runner = group.start(
                "flwr-run",
                flwr_run_command(app, {"config-file": str(config_file), "run-dir": str(run_dir)}),
                flower_env(federation.flwr_home),
            )
            # Under load a SuperNode can register late or miss a round (round_timeout_s): the one killed is the
            # first whose state is on disk once a round is recorded.
            wait_until(
                lambda: len(metrics(run_dir)) >= 1 and client_with_state(state_dir, config.num_clients) is not None,
                DEADLINE_S,
                "a round recorded and a client's state on disk",
                run_dir,
            )
            victim = client_with_state(state_dir, config.num_clients)
            assert victim is not None
            name = f"client-{victim:03d}"
            group.stop(nodes[victim], signal.SIGKILL)  # crash: no goodbye to the SuperLink
            killed_after = len(metrics(run_dir))

            # Lost: sampled and timed out (named in dropped_clients) or, once the SuperLink has deregistered its
            # node, no longer sampled (its columns empty); either way the round goes on with the other two.
            def lost_rounds() -> list[dict]:
                return [
                    r
                    for r in metrics(run_dir)[killed_after:]
                    if name in r["dropped_clients"] or not r.get(f"local_decay/{name}")
                ]

            wait_until(lambda: bool(lost_rounds()), DEADLINE_S, f"a round without {name}", run_dir)
            run_key = json.loads((run_dir / "run.json").read_text())["run_key"]
            rounds_before_restart = newest_state(state_dir / run_key, name)["rounds_done"]
            start_supernode(group, federation, victim, node_config_for(config, partition, victim, state_dir))
            wait_until(lambda: (run_dir / "summary.json").is_file(), DEADLINE_S, "the end of the run", run_dir)
            assert runner.wait(timeout=60) == 0
    finally:
        group.stop_all()
    rows = metrics(run_dir)
    assert [int(r["round"]) for r in rows] == list(range(1, 7))
    lost = lost_rounds()
    assert all(int(r["clients_used"]) == 2 for r in lost)
    rejoined = [r for r in rows[rows.index(lost[0]) + 1 :] if r.get(f"local_decay/{name}")]
    assert rejoined, f"{name} must take part again after its restart"
    final_state = newest_state(state_dir / run_key, name)
    # It resumed from its own disk: its round counter continued instead of starting over.
    assert final_state["rounds_done"] == rounds_before_restart + len(rejoined)
    assert final_state["rounds_done"] > len(rejoined)


def test_a_killed_server_resumes_from_its_checkpoint_without_repeating_rounds(tmp_path):
    config = tiny_config(tmp_path, rounds=5, clients=2)
    ensure_partition(config, progress=lambda _: None)
    yaml_path = write_resolved_config(tmp_path, config)
    command = [sys.executable, "-m", "fedora_server.cli", "run", str(yaml_path), "--processes"]
    first = subprocess.Popen(
        command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ, PYTHONUNBUFFERED="1")
    )
    try:
        wait_until(lambda: len(list((tmp_path / "runs").glob("*"))) == 1, 60, "the run directory")
        run_dir = next((tmp_path / "runs").glob("*"))
        wait_until(lambda: len(metrics(run_dir)) >= 2, DEADLINE_S, "round 2")
        serverapps = [
            pid for pid in descendants(first.pid) if b"flwr-serverapp" in Path(f"/proc/{pid}/cmdline").read_bytes()
        ]
        assert serverapps, "the ServerApp runs as its own process"
        os.kill(serverapps[0], signal.SIGKILL)
        first.wait(timeout=120)  # the launcher notices and stops everything else it started
    finally:
        if first.poll() is None:
            first.send_signal(signal.SIGTERM)
            first.wait(timeout=60)
    completed = int(torch.load(run_dir / "checkpoints" / "latest.pt", weights_only=True)["round"])
    assert 2 <= completed < 5 and not (run_dir / "summary.json").exists()
    started = time.monotonic()
    resumed = subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "run", "--resume", str(run_dir), "--processes"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=DEADLINE_S,
    )
    assert resumed.returncode == 0, resumed.stdout[-3000:] + resumed.stderr[-3000:]
    assert f"resuming {run_dir} after round {completed}" in resumed.stdout
    rounds = [int(r["round"]) for r in metrics(run_dir)]
    assert rounds == [1, 2, 3, 4, 5], rounds  # none lost, none repeated
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rounds"] == 5
    print(f"resume took {time.monotonic() - started:.1f} s for {5 - completed} rounds")


@contextmanager
def a_long_federation(tmp_path: Path) -> Iterator[tuple[subprocess.Popen, Path]]:
    """`fedora run` of a 200-round federation in its own session, once round 1 is recorded; stopped after."""
    config = tiny_config(tmp_path, rounds=200, clients=2)
    ensure_partition(config, progress=lambda _: None)
    yaml_path = write_resolved_config(tmp_path, config)
    fedora = subprocess.Popen(
        [sys.executable, "-m", "fedora_server.cli", "run", str(yaml_path)],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_until(lambda: len(list((tmp_path / "runs").glob("*"))) == 1, 60, "the run directory")
        run_dir = next((tmp_path / "runs").glob("*"))
        wait_until(lambda: len(metrics(run_dir)) >= 1, DEADLINE_S, "round 1")
        yield fedora, run_dir
    finally:
        if fedora.poll() is None:
            fedora.terminate()
            fedora.wait(timeout=120)


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGKILL], ids=["SIGHUP", "SIGKILL"])
def test_the_superlink_speaks_only_tls_and_every_process_stops_when_fedora_dies(tmp_path, sig):
    with a_long_federation(tmp_path) as (fedora, run_dir):
        speaks_only_tls_with_a_ca_only_its_user_can_read(tmp_path, run_dir)
        marker = f"FLWR_HOME={run_dir / '.flwr'}".encode() + b"\0"
        assert len(marked_processes(marker)) >= 3  # SuperLink, flwr run, the simulation and Ray's
        os.kill(fedora.pid, sig)
        fedora.wait(timeout=120)
        # Seconds on a quiet machine; the suite on a slow host failed this case, its processes gone when checked later.
        wait_until(lambda: not marked_processes(marker), 180, "every process of the run to stop")


def speaks_only_tls_with_a_ca_only_its_user_can_read(tmp_path: Path, run_dir: Path) -> None:
    """The local SuperLink of a running federation: `flwr ls` without its CA is refused, with it answered."""
    tls = run_dir / ".flwr" / "tls"
    assert tls.stat().st_mode & 0o777 == 0o700
    assert all(path.stat().st_mode & 0o777 == 0o600 for path in tls.iterdir())
    address = tomllib.loads((run_dir / ".flwr" / "config.toml").read_text())["superlink"]["fedora"]["address"]

    def list_runs(home: Path, connection: str) -> subprocess.CompletedProcess:
        home.mkdir()
        (home / "config.toml").write_text(
            f'[superlink]\ndefault = "probe"\n\n[superlink.probe]\naddress = "{address}"\n{connection}\n'
        )
        return subprocess.run(
            [str(Path(sys.executable).parent / "flwr"), "ls"],
            capture_output=True,
            text=True,
            timeout=60,
            env=dict(os.environ, FLWR_HOME=str(home)),
        )

    assert list_runs(tmp_path / "insecure", "insecure = true").returncode != 0
    assert list_runs(tmp_path / "with-ca", f'root-certificates = "{tls / "ca.crt"}"').returncode == 0
