"""The datasets and reference returns a run needs, built on first use from the run's task."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch

from common.algorithm.device import has_native_bf16, processor_name, training_device
from common.data.partitions import (
    client_dataset_path,
    is_partition,
    read_partition_manifest,
)
from common.data.provenance import describe_difference
from common.data.transitions import check_matches_model, load_npz
from common.runs.config import ConfigError, ExperimentConfig, data_dir, partition_dir
from common.runs.offline import check_client_datasets, is_offline, run_task
from common.tasks import get_task


def check_runnable(config: ExperimentConfig) -> None:
    """What can be checked before a run directory exists: the task and its levels, the device here, and (task
    offline) every client's file."""
    run_task(config).check_levels(config.client_mix)
    check_precision(config, training_device(config.device))
    check_client_datasets(config)


def check_precision(config: ExperimentConfig, device: torch.device) -> None:
    """bf16 runs only where the device computes it natively, unless the config says ``emulated_bf16: true``
    (oneDNN emulates it elsewhere: more than 6x slower than fp32 on an AVX2-only CPU)."""
    if config.precision == "bf16" and not config.emulated_bf16 and not has_native_bf16(device):
        raise ConfigError(
            f"config field 'precision' = 'bf16', but {processor_name(device)} has no native bfloat16 (no "
            "AVX512-BF16 or AMX): it would run emulated, many times slower than fp32; use precision auto or "
            "fp32, or set emulated_bf16: true to run it anyway"
        )


def check_partition(config: ExperimentConfig, partition: Path) -> None:
    """Every client's file of the partition is a readable dataset that fits the task's model, before any
    process starts: a client that cannot train is one line now, not a failure in every round."""
    if is_offline(config):
        return  # no partition: check_runnable has checked each client's own file
    spec = get_task(config.task).model_spec(config.hidden_sizes)
    for index in range(config.num_clients):
        path = client_dataset_path(partition, index)
        check_matches_model(load_npz(path), spec.obs_dim, spec.action_dim, str(path))


def ensure_partition(config: ExperimentConfig, progress: Callable[[str], None] = print) -> Path:
    """The config's client partition: the one named by ``partition_dir``, or the built-in one, built once and
    rebuilt when its key (what made it: behaviour files, levels, seed, simulator versions ...) has changed."""
    directory = partition_dir(config)
    if is_offline(config):  # the clients' own files (client_datasets); nothing to build
        return directory
    if config.partition_dir:  # the user's own data: used as it is
        if is_partition(directory):
            return directory
        raise ConfigError(f"{directory}: field 'partition_dir' points to a directory without manifest.json")
    task = get_task(config.task)
    stale = None
    if is_partition(directory):
        wanted = task.partition_provenance(config.client_mix, config.transitions_per_client, config.seed)
        stale = describe_difference(read_partition_manifest(directory).get("provenance"), wanted)
        if stale is None:
            return directory
        progress(f"{directory}: rebuilding, the cached partition is stale: {stale}")
    return task.build_partition(
        config.client_mix, config.transitions_per_client, directory, config.seed, progress, replace=stale is not None
    )


def reference_returns(config: ExperimentConfig) -> tuple[float, float]:
    """(random, expert) returns of the config's task: the normalized score's 0 and 100."""
    return run_task(config).reference_returns(data_dir(config))


def behaviour_returns(config: ExperimentConfig) -> dict[str, float]:
    """The return of each behaviour policy the config's clients' data came from (its ``client_mix`` levels)."""
    return run_task(config).behaviour_returns(data_dir(config), config.client_mix)
