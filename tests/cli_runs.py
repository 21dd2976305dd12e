"""``fedora run`` in a subprocess with a tiny budget: the real entry point, as a user starts it."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TINY = [
    "task=pendulum",
    "rounds=2",
    "local_epochs=1",
    "transitions_per_client=300",
    "client_mix={expert: 1, random: 1}",
    "hidden_sizes=32,32",
    "eval_episodes=2",
    "final_eval_episodes=2",
    "batch_size=64",
    "precision=fp32",  # the engines compare to float rounding; bf16's own tests set it
]


# 600 s: a tiny Flower federation took up to 172 s on a loaded CI machine, and when Ray's local start crashes
# `fedora run` starts the simulation again, paying Flower's start-up twice (a 300 s limit failed a stop so).
def run_fedora(tmp_path: Path, *extra: str, timeout: int = 600) -> tuple[subprocess.CompletedProcess, Path]:
    sets = [
        arg
        for item in [*TINY, f"output_dir={tmp_path / 'runs'}", f"data_dir={tmp_path / 'data'}"]
        for arg in ("--set", item)
    ]
    process = subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "run", *sets, *extra],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    run_dirs = sorted((tmp_path / "runs").glob("*"))
    assert process.returncode == 0, process.stdout[-4000:] + process.stderr[-4000:]
    assert len(run_dirs) == 1
    return process, run_dirs[0]


def check_run_dir(run_dir: Path, rounds: int) -> dict:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rounds"] == rounds
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [int(r["round"]) for r in rows] == list(range(1, rounds + 1))
    assert all(int(r["clients_used"]) == 2 for r in rows)
    for name in ("policy_value", "federated_policy_value", "actor_weight", "local_decay", "critic_loss"):
        assert rows[-1][f"{name}/client-000"] != "" and rows[-1][f"{name}/client-001"] != ""
    weights = float(rows[-1]["actor_weight/client-000"]) + float(rows[-1]["actor_weight/client-001"])
    assert weights == pytest.approx(1.0)
    for name in ("config.yaml", "server_return.png", "client_weights.png", "policy.npz", "checkpoints/latest.pt"):
        assert (run_dir / name).is_file(), name
    assert list((run_dir / "tensorboard").glob("events.out.tfevents.*"))
    return summary
