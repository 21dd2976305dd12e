"""Run directories and client naming shared by the launcher, the ServerApp and the ClientApp."""

from __future__ import annotations

import time
from pathlib import Path

from common.config import ExperimentConfig
from common.tasks import load_manifest, partition_dir


def client_name(index: int) -> str:
    return f"client-{index:03d}"


def new_run_dir(config: ExperimentConfig) -> Path:
    """``runs/<task>__<algorithm>__seed<k>__<time>``: the name says what ran."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(config.output_dir) / f"{config.task}__{config.algorithm}__seed{config.seed}__{stamp}"
    run_dir, suffix = base, 1
    while run_dir.exists():
        suffix += 1
        run_dir = base.with_name(f"{base.name}-{suffix}")
    run_dir.mkdir(parents=True)
    return run_dir.resolve()


def client_levels_by_name(config: ExperimentConfig) -> dict[str, str]:
    """Each client's data level, for reporting only; empty when the partition's manifest is not on this host."""
    directory = partition_dir(config)
    if not (directory / "manifest.json").is_file():
        return {}
    return {client_name(entry["index"]): entry["level"] for entry in load_manifest(directory)["clients"]}
