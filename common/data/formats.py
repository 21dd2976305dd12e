"""Offline dataset files: Minari datasets, D4RL-format HDF5 and the project's ``.npz``, read into one type.

Sources a client or a build may name (:func:`load_source`):

* a Minari dataset id present on disk, e.g. ``fedora/hopper/expert-v0`` (built by this project) or
  ``mujoco/hopper/expert-v0`` (Farama's, if downloaded), under ``$MINARI_DATASETS_PATH``
  (default ``~/.minari/datasets``); a Minari dataset directory path works too;
* a D4RL-format HDF5 file (``*.hdf5`` / ``*.h5``);
* the project's own ``*.npz`` (:func:`common.data.transitions.save_npz`), e.g. a partition's ``client_<k>.npz``.

A Minari dataset on disk is ``<root>/<namespace>/<name>/data/{main_data.hdf5, metadata.json}``; in the HDF5
file each ``episode_<i>`` group holds ``observations`` [T+1, obs_dim], ``actions`` [T, act_dim], ``rewards``,
``terminations`` and ``truncations`` [T]. We write it with ``minari.create_dataset_from_buffers`` into a
staging directory and rename it into place, so an interrupted build leaves nothing that looks valid.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from collections.abc import Iterable
from pathlib import Path

import gymnasium as gym
import h5py
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer

from common.data.provenance import PROVENANCE_FILE
from common.data.transitions import (
    DATASET_FIELDS,
    FLAG_FIELDS,
    DatasetError,
    TransitionDataset,
    check_flags,
    load_npz,
    validate,
)
from common.files import staged_directory, write_json

MAX_COMPRESSION = 1000  # declared bytes per stored byte a compressed HDF5 dataset may claim (gzip's limit is ~1032)
# One episode as collected or stored: observations [T+1], actions, rewards, terminations, truncations [T].
Episode = dict[str, np.ndarray]


class DatasetExists(DatasetError):
    """The dataset directory is there already and was not to be replaced."""


def datasets_root() -> Path:
    """Where Minari datasets live: ``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets`` (Minari's rule)."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


def dataset_dir(dataset_id: str, root: Path | None = None) -> Path:
    return (root or datasets_root()) / dataset_id


def write_minari_dataset(
    dataset_id: str,
    episodes: list[Episode],
    env_id: str,
    description: str,
    root: Path | None = None,
    overwrite: bool = False,
    ref_scores: tuple[float, float] | None = None,
    provenance: dict | None = None,
) -> Path:
    """Write ``episodes`` as Minari dataset ``dataset_id`` under ``root``; atomic: staged, then renamed. A
    ``provenance`` key is stored beside Minari's files (:mod:`common.data.provenance`)."""
    root = Path(root or datasets_root())
    final = dataset_dir(dataset_id, root)
    if final.exists() and not overwrite:
        raise DatasetExists(f"{final}: dataset '{dataset_id}' already exists (pass overwrite=True / --overwrite)")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    with staged_directory(final, replace=overwrite) as staging:
        minari_root = staging / ".minari"
        try:
            os.environ["MINARI_DATASETS_PATH"] = str(minari_root)  # Minari resolves every path from this variable
            buffers = [
                EpisodeBuffer(
                    id=i,
                    observations=e["observations"],
                    actions=e["actions"],
                    rewards=e["rewards"],
                    terminations=e["terminations"],
                    truncations=e["truncations"],
                )
                for i, e in enumerate(episodes)
            ]
            scores = {"ref_min_score": ref_scores[0], "ref_max_score": ref_scores[1]} if ref_scores else {}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Minari warns about every unset optional metadata field
                minari.create_dataset_from_buffers(
                    dataset_id=dataset_id,
                    buffer=buffers,
                    env=gym.spec(env_id),
                    algorithm_name=description,
                    author="FEDORA reproduction",
                    description=description,
                    data_format="hdf5",
                    **scores,
                )
        finally:
            if previous is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = previous
        for child in (minari_root / dataset_id).iterdir():
            os.replace(child, staging / child.name)
        for depth in range(dataset_id.count("/")):  # Minari's namespace metadata, for `minari list local`
            namespace = "/".join(dataset_id.split("/")[: depth + 1])
            marker = root / namespace / "namespace_metadata.json"
            if not marker.exists() and (minari_root / namespace / "namespace_metadata.json").exists():
                marker.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(minari_root / namespace / "namespace_metadata.json", marker)
        shutil.rmtree(minari_root)
        if provenance is not None:
            write_json(staging / PROVENANCE_FILE, provenance)
    return final


def read_minari_metadata(data_dir: Path) -> dict:
    path = data_dir / "metadata.json"
    if not path.is_file():
        raise DatasetError(f"{path}: missing Minari metadata file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None


def episodes_to_dataset(episodes: Iterable[Episode], source: str) -> TransitionDataset:
    parts: dict[str, list[np.ndarray]] = {f: [] for f in DATASET_FIELDS}
    for index, episode in enumerate(episodes):
        where = f"{source} episode_{index}"
        try:
            observations = np.asarray(episode["observations"])
            actions, rewards = np.asarray(episode["actions"]), np.asarray(episode["rewards"])
            terminations, truncations = np.asarray(episode["terminations"]), np.asarray(episode["truncations"])
        except KeyError as error:
            raise DatasetError(f"{where}: missing field {error}") from None
        steps = len(rewards)
        if observations.ndim != 2:
            raise DatasetError(
                f"{where}: field 'observations' has shape {observations.shape}; "
                "only flat Box observations are supported"
            )
        if len(observations) != steps + 1:
            raise DatasetError(
                f"{where}: field 'observations' has {len(observations)} rows, expected {steps + 1} (rewards + 1)"
            )
        for name, value in (("actions", actions), ("terminations", terminations), ("truncations", truncations)):
            if len(value) != steps:
                raise DatasetError(f"{where}: field '{name}' has {len(value)} rows but 'rewards' has {steps}")
        parts["observations"].append(observations[:-1])
        parts["next_observations"].append(observations[1:])
        parts["actions"].append(actions.reshape(steps, -1))
        parts["rewards"].append(rewards)
        parts["terminals"].append(terminations)
        parts["timeouts"].append(truncations)
    if not parts["rewards"]:
        raise DatasetError(f"{source}: field 'episodes' is empty; the dataset holds no episode")
    return validate({f: np.concatenate(v) for f, v in parts.items()}, source)


def load_minari(dataset: str | Path) -> TransitionDataset:
    """A Minari dataset by id (under :func:`datasets_root`) or by directory; HDF5 read directly with h5py,
    other storage formats through ``minari.load_dataset``."""
    path = Path(dataset)
    if not (path.is_dir() and (path / "data").is_dir()):
        path = dataset_dir(str(dataset))
    data_dir = path / "data"
    if not data_dir.is_dir():
        found = (p.parent.parent.relative_to(datasets_root()) for p in datasets_root().glob("**/data/metadata.json"))
        local = sorted(str(p) for p in found if not any(part.startswith(".") for part in p.parts))  # skip staging
        raise DatasetError(
            f"{dataset}: no Minari dataset at {path} (MINARI_DATASETS_PATH={datasets_root()}; "
            f"local datasets: {', '.join(local) or 'none'})"
        )
    metadata = read_minari_metadata(data_dir)
    data_format = metadata.get("data_format", "hdf5")
    if data_format != "hdf5":
        loaded = minari.MinariDataset(str(data_dir))
        return episodes_to_dataset(
            (
                {k: getattr(e, k) for k in ("observations", "actions", "rewards", "terminations", "truncations")}
                for e in loaded.iterate_episodes()
            ),
            str(data_dir),
        )
    return _load_minari_hdf5(data_dir / "main_data.hdf5")


def _load_minari_hdf5(file_path: Path) -> TransitionDataset:
    if not file_path.is_file():
        raise DatasetError(f"{file_path}: missing Minari data file")
    try:
        with h5py.File(file_path, "r") as file:
            names = sorted((k for k in file if k.startswith("episode_")), key=lambda k: int(k.split("_")[1]))
            episodes = []
            for name in names:  # h5py's low-level calls: twice as fast as file[name][key][()] for many small episodes
                group = h5py.h5g.open(file.id, name.encode())
                episode = {}
                for key in ("observations", "actions", "rewards", "terminations", "truncations"):
                    if group.links.exists(key.encode()):
                        stored = h5py.h5d.open(group, key.encode())
                        check_declared_size(stored, file_path, f"{name}/{key}")
                        episode[key] = np.empty(stored.shape, dtype=stored.dtype)
                        stored.read(h5py.h5s.ALL, h5py.h5s.ALL, episode[key])
                episodes.append(episode)
    except (OSError, KeyError, ValueError) as error:
        raise DatasetError(f"{file_path}: not a readable HDF5 file ({error})") from None
    return episodes_to_dataset(episodes, str(file_path))


def check_declared_size(stored: h5py.h5d.DatasetID, path: Path, field: str) -> None:
    """Before reading: a dataset's declared shape must be backed by the data the file holds (an 8 KB file can
    declare (10^10, 11) float64 over unwritten chunks, and reading it would allocate 820 GiB). Compressed data
    may hold up to ``MAX_COMPRESSION`` times its stored bytes (plus 16 MiB, a cost any read may have)."""
    declared = int(np.prod(stored.shape, dtype=object)) * stored.dtype.itemsize
    held = stored.get_storage_size()
    compressed = stored.get_create_plist().get_nfilters() > 0
    if declared > (held * MAX_COMPRESSION + 2**24 if compressed else held):
        raise DatasetError(
            f"{path}: field '{field}' declares shape {stored.shape} {stored.dtype} "
            f"({declared:,} bytes) but the file holds {held:,} bytes of it"
        )


def load_d4rl_hdf5(path: str | Path) -> TransitionDataset:
    """A D4RL-format HDF5 file. Without ``next_observations``, s' is the following row; rows whose successor is
    unknown (the row flagged ``timeouts`` and an unflagged final row) are dropped, as D4RL's ``qlearning_dataset``
    does, and the row before each dropped one becomes the episode's truncated end. Terminal rows are kept (their
    s' is masked by d = 1 in the TD target)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with h5py.File(path, "r") as file:
            if any(k.startswith("episode_") for k in file):
                return _load_minari_hdf5(path)  # a Minari main_data.hdf5 named directly
            stored = {key: file[key] for key in DATASET_FIELDS if key in file and isinstance(file[key], h5py.Dataset)}
            for key, dataset in stored.items():
                check_declared_size(dataset.id, path, key)
            arrays = {key: dataset[()] for key, dataset in stored.items()}
    except OSError as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({error})") from None
    for field, value in arrays.items():
        if np.ndim(value) == 0 or len(value) == 0:
            raise DatasetError(
                f"{path}: field '{field}' is {'a scalar' if np.ndim(value) == 0 else 'empty'}; "
                "expected one row per transition"
            )
    if "next_observations" in arrays:
        return validate(arrays, str(path))
    for field in ("observations", "actions", "rewards", "terminals", "timeouts"):
        if field not in arrays:
            raise DatasetError(
                f"{path}: missing field '{field}' "
                "(a D4RL file needs observations, actions, rewards, terminals, timeouts)"
            )
    n = len(arrays["rewards"])
    for field in ("observations", "actions", "terminals", "timeouts"):
        if len(arrays[field]) != n:
            raise DatasetError(f"{path}: field '{field}' has {len(arrays[field])} rows but 'rewards' has {n}")
    for field in FLAG_FIELDS:
        check_flags(np.asarray(arrays[field]), field, str(path))  # before the cast: b"False" would become True
    terminals = np.asarray(arrays["terminals"]).astype(bool)
    timeouts = np.asarray(arrays["timeouts"]).astype(bool)
    successor_unknown = timeouts & ~terminals
    successor_unknown[-1] |= not terminals[-1]
    keep = ~successor_unknown
    next_observations = np.concatenate([arrays["observations"][1:], arrays["observations"][-1:]])
    new_timeouts = np.zeros(n, dtype=bool)
    new_timeouts[:-1] = successor_unknown[1:] & ~terminals[:-1]  # the row before a dropped one ends its episode
    derived = {
        "observations": arrays["observations"][keep],
        "actions": arrays["actions"][keep],
        "rewards": arrays["rewards"][keep],
        "next_observations": next_observations[keep],
        "terminals": terminals[keep],
        "timeouts": new_timeouts[keep],
    }
    return validate(derived, str(path))


def load_source(source: str | Path) -> TransitionDataset:
    """Dispatch on the form: ``*.hdf5`` / ``*.h5`` (D4RL or Minari file), ``*.npz`` (project), else a Minari id
    or dataset directory."""
    text = str(source)
    if text.endswith((".hdf5", ".h5")):
        return load_d4rl_hdf5(text)
    if text.endswith(".npz"):
        return load_npz(text)
    return load_minari(text)
