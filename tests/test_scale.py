"""The paper's main federation shape on one machine: 50 clients, 20 sampled a round (tiny local budgets)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from tests.cli_runs import run_fedora

pytestmark = pytest.mark.slow  # 50 SuperNodes in Flower's simulation


def sampled_clients(run_dir: Path) -> list[set[str]]:
    rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
    assert [int(r["clients_used"]) for r in rows] == [20, 20]
    return [{k.split("/", 1)[1] for k, v in r.items() if k.startswith("actor_weight/") and v} for r in rows]


def test_fifty_clients_twenty_sampled_per_round(tmp_path):
    shape = ["client_mix={expert: 25, random: 25}", "clients_per_round=20", "eval_episodes=1", "final_eval_episodes=1"]
    sets = [arg for item in shape for arg in ("--set", item)]
    _, run_dir = run_fedora(tmp_path / "flower", *sets)
    sampled = sampled_clients(run_dir)
    assert all(len(names) == 20 for names in sampled)
    assert sampled[0] != sampled[1]  # sampled afresh each round
    # the seed's draw, whichever engine runs the clients
    assert sampled_clients(run_fedora(tmp_path / "batched", *sets, "--set", "engine=batched")[1]) == sampled
    peaks = json.loads((run_dir / "logs" / "memory.json").read_text())
    assert any("flwr-simulation" in p["program"] for p in peaks)
    for peak in sorted(peaks, key=lambda p: -p["peak_rss_mb"])[:5]:
        print(f"peak RSS {peak['peak_rss_mb']:8.1f} MB  {peak['program']}")
