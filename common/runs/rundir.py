"""Run directories: ``<output_dir>/<task>__<algorithm>__seed<k>__<time>``, named so that the name says what ran."""

from __future__ import annotations

import os
import time
from pathlib import Path

from common.data.partitions import client_levels, client_sizes, is_partition
from common.runs.config import ConfigError, ExperimentConfig, partition_dir


def new_run_dir(config: ExperimentConfig) -> Path:
    """Create a fresh run directory; a concurrent twin started in the same second gets the next suffix."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(config.output_dir) / f"{config.task}__{config.algorithm}__seed{config.seed}__{stamp}"
    try:
        base.parent.mkdir(parents=True, exist_ok=True)
        for suffix in range(1, 10_000):
            run_dir = base if suffix == 1 else base.with_name(f"{base.name}-{suffix}")
            try:
                os.mkdir(run_dir)  # atomic: exactly one of two racing runs creates each name
            except FileExistsError:
                continue
            return run_dir.resolve()
    except OSError as error:
        raise ConfigError(f"{base.parent}: field 'output_dir' = {config.output_dir!r} cannot hold a run directory "
                          f"({error.strerror})") from None
    raise FileExistsError(f"{base}: no free run-directory name")


def client_levels_by_name(config: ExperimentConfig) -> dict[str, str]:
    """Each client's data level, for reporting only; empty when the partition's manifest is not on this host."""
    directory = partition_dir(config)
    return client_levels(directory) if is_partition(directory) else {}


def client_sizes_by_name(config: ExperimentConfig) -> dict[str, int]:
    """Each client's |D_i| as the partition on this host records it (simulation); empty elsewhere."""
    directory = partition_dir(config)
    return client_sizes(directory) if is_partition(directory) else {}
