"""Run directories: ``<output_dir>/<task>__<algorithm>__seed<k>__<time>``, named so that the name says what ran.

A run directory belongs to one resolved config: ``config.yaml`` says it for people (and ``--resume``), and
``run.json`` keeps the config the run started with, so an edit to ``config.yaml`` is refused, not followed.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import shutil
import time
from pathlib import Path
from typing import Any

import yaml

from common.data.partitions import client_levels, client_sizes, is_partition
from common.files import write_json
from common.runs.config import (
    ConfigError,
    ExperimentConfig,
    check_memory,
    partition_dir,
    resolve,
    to_dict,
)
from common.runs.offline import run_task
from common.runs.recorder import write_resolved_config

RUN_RECORD = "run.json"
# Fields that say where a run lives, not what it is: a moved run, or a data cache elsewhere, is the same run.
PLACE_FIELDS = ("output_dir", "data_dir")
# A run is extended by raising ``rounds`` in its config.yaml and resuming (README): not a change of run.
EXTENDABLE_FIELDS = ("rounds",)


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
        raise ConfigError(
            f"{base.parent}: field 'output_dir' = {config.output_dir!r} cannot hold a run directory ({error.strerror})"
        ) from None
    raise FileExistsError(f"{base}: no free run-directory name")


def new_run_key() -> str:
    return secrets.token_hex(16)


def claim_run_dir(run_dir: Path, config: ExperimentConfig) -> Path:
    """Make ``run_dir`` the home of ``config``: a new one records it (``config.yaml``, ``run.json``); one that
    already belongs to another config is refused, naming the fields. Returns ``config.yaml``."""
    differing = recorded_differences(run_dir, config)
    if differing:
        raise ConfigError(
            f"{run_dir}: this run directory belongs to a run with other values of field(s) "
            f"{', '.join(differing)}; use another directory, or delete that one"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / RUN_RECORD
    record = json.loads(path.read_text()) if path.is_file() else {"run_key": new_run_key()}
    if "config" not in record:  # new, or a run from before the record kept its config
        write_json(path, {**record, "config": to_dict(config)})
    return write_resolved_config(run_dir, config)


def recorded_differences(run_dir: Path, config: ExperimentConfig) -> list[str]:
    """The fields (but where it lives) in which ``config`` differs from what ``run_dir`` records: its
    ``config.yaml`` and the config its run started with; empty for a directory that records none. A field the
    record lacks was added after its run was made, and a new field's default keeps the behaviour from before
    it: so the run matches a plan that leaves the field at its default."""
    records = [
        (recorded, same_run)
        for recorded, same_run in (
            (_recorded_yaml(run_dir / "config.yaml"), PLACE_FIELDS),
            (started_config(run_dir), PLACE_FIELDS + EXTENDABLE_FIELDS),
        )
        if recorded is not None
    ]
    if not records:  # a new directory: no config to compare (most of a grid being planned)
        return []
    planned = to_dict(config)
    defaults = unset_values(config, {key for recorded, _ in records for key in planned if key not in recorded})
    differing: list[str] = []
    for recorded, same_run in records:
        differing += [
            key
            for key, value in planned.items()
            if key not in same_run and key not in differing and recorded.get(key, defaults.get(key)) != value
        ]
    return differing


def unset_values(config: ExperimentConfig, fields: set[str]) -> dict[str, Any]:
    """What each of ``fields`` would be in ``config`` had it been left unset: its default, resolved (a default of
    None is filled from the rest of the config); empty where that combination does not validate."""
    if not fields:
        return {}
    unset = {field: getattr(ExperimentConfig(), field) for field in fields}
    try:
        resolved = to_dict(resolve(dataclasses.replace(config, **unset)))
    except ConfigError:
        return {}
    return {field: resolved[field] for field in fields}


def started_config(run_dir: Path) -> dict[str, Any] | None:
    """The resolved config the run in ``run_dir`` started with (``run.json``); None for runs from before it was
    kept."""
    path = run_dir / RUN_RECORD
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ConfigError(f"{path}: not a readable run record ({error})") from None
    if not isinstance(record, dict):
        raise ConfigError(f"{path}: expected a mapping, found a {type(record).__name__}")
    config = record.get("config")
    if config is not None and not isinstance(config, dict):
        raise ConfigError(f"{path}: key 'config' is not a mapping of field: value")
    return config


def check_started_with(run_dir: Path, config: ExperimentConfig, config_file: Path) -> None:
    """A resumed run goes on with the config it started with: an edited ``config.yaml`` is refused, but for
    more ``rounds``."""
    started = started_config(run_dir)
    if started is None:
        return
    differing = [
        key
        for key, value in to_dict(config).items()
        if key not in PLACE_FIELDS + EXTENDABLE_FIELDS and started.get(key) != value
    ]
    if differing:
        raise ConfigError(
            f"{config_file}: differs in field(s) {', '.join(differing)} from the config this run "
            f"started with ({run_dir / RUN_RECORD}); restore them, or start a new run"
        )


def _recorded_yaml(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        recorded = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ConfigError(f"{path}: not a readable config ({' '.join(str(error).split())})") from None
    if not isinstance(recorded, dict):
        raise ConfigError(f"{path}: expected a mapping of field: value at the top level")
    return recorded


def read_summary(run_dir: Path) -> dict[str, Any] | None:
    """The run's summary.json, or None before it ends; a damaged one is one error naming it."""
    path = run_dir / "summary.json"
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ConfigError(
            f"{path}: not a readable run summary ({error}); delete it to let --resume finish the run"
        ) from None
    if not isinstance(summary, dict):
        raise ConfigError(f"{path}: expected a mapping, found a {type(summary).__name__}")
    return summary


def available_memory() -> int:
    """Bytes this host can give a new run now: MemAvailable, else the physical memory."""
    try:
        with open("/proc/meminfo") as stream:
            for line in stream:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def check_fits_memory(config: ExperimentConfig, source: str = "config") -> None:
    """Client counts, dataset, batch and hidden sizes against the memory they imply, before anything is built."""
    spec = run_task(config).model_spec(config.hidden_sizes)
    check_memory(config, spec.obs_dim, spec.action_dim, available_memory(), source)


def remove_failed_start(run_dir: Path) -> bool:
    """Remove a run directory this command made whose run never recorded a round; True if it did."""
    if (run_dir / "metrics.csv").exists() or (run_dir / "checkpoints").exists():
        return False
    shutil.rmtree(run_dir, ignore_errors=True)
    return True


def client_levels_by_name(config: ExperimentConfig) -> dict[str, str]:
    """Each client's data level, for reporting only; empty when the partition's manifest is not on this host."""
    directory = partition_dir(config)
    return client_levels(directory) if is_partition(directory) else {}


def client_sizes_by_name(config: ExperimentConfig) -> dict[str, int]:
    """Each client's |D_i| as the partition on this host records it (simulation); empty elsewhere."""
    directory = partition_dir(config)
    return client_sizes(directory) if is_partition(directory) else {}
