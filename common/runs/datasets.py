"""The datasets and reference returns a run needs, built on first use from the run's task."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from common.data.partitions import is_partition
from common.runs.config import ConfigError, ExperimentConfig, data_dir, partition_dir
from common.tasks import get_task


def ensure_partition(config: ExperimentConfig, progress: Callable[[str], None] = print) -> Path:
    """The config's client partition: the one named by ``partition_dir``, or the built-in one, built once."""
    directory = partition_dir(config)
    if is_partition(directory):
        return directory
    if config.partition_dir:
        raise ConfigError(f"{directory}: field 'partition_dir' points to a directory without manifest.json")
    return get_task(config.task).build_partition(config.client_mix, config.transitions_per_client, directory,
                                                 config.seed, progress)


def reference_returns(config: ExperimentConfig) -> tuple[float, float]:
    """(random, expert) returns of the config's task: the normalized score's 0 and 100."""
    return get_task(config.task).reference_returns(data_dir(config))
