"""The runs layer's side of ``task: offline``: the task a config describes, and its clients' files.

Each client's file is read in its own format (``.npz``, D4RL HDF5, Minari directory;
:func:`common.data.formats.load_source`). The launcher checks every file before anything is written
(:func:`check_client_datasets`) and learns what the config leaves out from them (:func:`complete_spaces`);
the server side is given :func:`server_view`: the config without a single client path.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from minari.serialization import deserialize_space  # Minari's own reader of its space format

from common.data.formats import load_source, read_minari_metadata
from common.data.transitions import DatasetError, TransitionDataset, check_matches_model
from common.runs.config import ConfigError, ExperimentConfig
from common.tasks import get_task
from common.tasks.base import Task
from common.tasks.offline import OFFLINE, OfflineTask


def run_task(config: ExperimentConfig) -> Task:
    """The task ``config`` runs: its own offline task, or a built-in or installed one by name."""
    if config.task != OFFLINE:
        return get_task(config.task)
    return OfflineTask.of(
        config.observation_dim,
        config.action_low,
        config.action_high,
        config.eval_env,
        config.eval_env_kwargs,
        config.reference_returns,
    )


def is_offline(config: ExperimentConfig) -> bool:
    return config.task == OFFLINE


def client_files(config: ExperimentConfig) -> dict[str, Path]:
    """Client name -> its dataset file, from ``client_datasets`` (relative paths: from the working directory)."""
    return {name: Path(path).expanduser() for name, path in config.client_datasets.items()}


def load_client_datasets(config: ExperimentConfig) -> dict[str, TransitionDataset]:
    return {name: load_source(path) for name, path in client_files(config).items()}


def minari_action_bounds(path: Path) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """A Minari dataset directory's action space as (low, high), or None for another format."""
    data_dir = path / "data"
    if not (path.is_dir() and (data_dir / "metadata.json").is_file()):
        return None
    serialized = read_minari_metadata(data_dir).get("action_space")
    if serialized is None:
        return None
    space = deserialize_space(serialized)
    if not hasattr(space, "low"):
        raise DatasetError(f"{path}: field 'action_space' is {type(space).__name__}, not a Box of continuous actions")
    return tuple(float(v) for v in np.ravel(space.low)), tuple(float(v) for v in np.ravel(space.high))


def complete_spaces(config: ExperimentConfig) -> ExperimentConfig:
    """``observation_dim`` and the action bounds the config leaves out, learned from the clients' files: the
    first file's observation width, a Minari dataset's action space. Files that disagree are
    :func:`check_client_datasets`' to refuse."""
    if not is_offline(config) or not config.client_datasets:
        return config
    files = client_files(config)
    updates: dict = {}
    if not config.action_low:
        for path in files.values():
            bounds = minari_action_bounds(path)
            if bounds is not None:
                updates["action_low"], updates["action_high"] = bounds
                break
        else:
            raise ConfigError(
                "task offline: fields 'action_low' / 'action_high' are not set and no client dataset "
                "is a Minari dataset whose action space would give them"
            )
    if not config.observation_dim:
        first = next(iter(files.values()))
        updates["observation_dim"] = load_source(first).obs_dim
    return dataclasses.replace(config, **updates)


def check_client_dataset(
    dataset: TransitionDataset, source: str, obs_dim: int, low: tuple[float, ...], high: tuple[float, ...]
) -> None:
    """One client's data fits the run: its widths, and every action within the bounds (one line naming the
    file, the field and the value otherwise). Readers already refuse missing fields and NaN or inf."""
    check_matches_model(dataset, obs_dim, len(low), source)
    low_a, high_a = np.asarray(low, dtype=np.float32), np.asarray(high, dtype=np.float32)
    outside = (dataset.actions < low_a) | (dataset.actions > high_a)
    if outside.any():
        row, dim = (int(v) for v in np.argwhere(outside)[0])
        raise DatasetError(
            f"{source}: field 'actions' row {row} dimension {dim} = {dataset.actions[row, dim]:g} "
            f"is outside the bounds [{low[dim]:g}, {high[dim]:g}] (action_low / action_high)"
        )


def check_client_datasets(config: ExperimentConfig) -> None:
    """Every client file of an offline run is readable and fits the run's spaces, before anything is written."""
    if not is_offline(config):
        return
    if not config.client_datasets:
        raise ConfigError(
            "task offline: field 'client_datasets' is empty; name each client's dataset file "
            "(a deployment's clients name theirs in their SuperNode's dataset-path)"
        )
    for path in client_files(config).values():
        check_client_dataset(
            load_source(path), str(path), config.observation_dim, config.action_low, config.action_high
        )
    task = run_task(config)
    if task.evaluates_online:
        assert isinstance(task, OfflineTask)
        task.check_eval_env()


def server_view(config: ExperimentConfig) -> ExperimentConfig:
    """What the server side is given: the config without the clients' paths (their count stays in client_mix)."""
    if not is_offline(config):
        return config
    return dataclasses.replace(config, client_datasets={})
