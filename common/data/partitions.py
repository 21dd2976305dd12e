"""Client partitions: one ``client_<k>.npz`` per client plus ``manifest.json``, the only place levels are recorded.

A client sees only its own ``.npz``; the manifest (each client's level, size, episodes and
return) is for building and reporting. Clients are named by :func:`client_name` everywhere:
in the partition, on the SuperNodes, in metrics.csv.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common.data.transitions import (
    DATASET_FIELDS,
    DatasetError,
    TransitionDataset,
    load_npz,
    save_npz,
)
from common.files import staged_directory, write_json

PARTITION_MANIFEST = "manifest.json"


def client_name(index: int) -> str:
    return f"client-{index:03d}"


def client_dataset_path(directory: Path, client_index: int) -> Path:
    """The file of client ``client_index`` in a partition (the name a simulated client looks for)."""
    return Path(directory) / f"client_{client_index:03d}.npz"


def is_partition(directory: str | Path) -> bool:
    return (Path(directory) / PARTITION_MANIFEST).is_file()


def episode_bounds(dataset: TransitionDataset) -> list[tuple[int, int]]:
    """[start, stop) of every episode; a trailing unfinished episode counts as one."""
    ends = np.flatnonzero((dataset.terminals > 0) | (dataset.timeouts > 0)) + 1
    if len(ends) == 0 or ends[-1] != len(dataset):
        ends = np.append(ends, len(dataset))
    starts = np.concatenate(([0], ends[:-1]))
    return list(zip(starts.tolist(), ends.tolist()))


def partition_episodes(
    datasets_by_level: Mapping[str, TransitionDataset],
    levels: Sequence[str],
    sizes: int | Sequence[int],
    seed: int = 0,
) -> list[TransitionDataset]:
    """Disjoint client datasets made of whole trajectories: client k of level L gets episodes of L's dataset,
    shuffled with ``seed``, until its size is as close as whole episodes allow to ``sizes[k]`` (at least one
    episode). An unfinished final episode in a source is marked truncated in the client's copy."""
    sizes = [int(sizes)] * len(levels) if isinstance(sizes, int | np.integer) else [int(s) for s in sizes]
    if len(sizes) != len(levels):
        raise DatasetError(f"sizes: {len(sizes)} sizes given for {len(levels)} clients")
    if any(s <= 0 for s in sizes):
        raise DatasetError(f"sizes: every client size must be positive, got {sizes}")
    rng = np.random.default_rng(seed)
    queues: dict[str, list[tuple[int, int]]] = {}
    for level in dict.fromkeys(levels):
        if level not in datasets_by_level:
            raise DatasetError(f"datasets_by_level: no dataset for level '{level}' named in the spec")
        bounds = episode_bounds(datasets_by_level[level])
        queues[level] = [bounds[i] for i in rng.permutation(len(bounds))]
    clients = []
    for k, (level, size) in enumerate(zip(levels, sizes)):
        queue, total = queues[level], 0
        taken: list[tuple[int, int]] = []
        while total < size:
            if not queue:
                needed = sum(s for lv, s in zip(levels, sizes) if lv == level)
                raise DatasetError(
                    f"level '{level}': dataset has {len(datasets_by_level[level])} transitions, "
                    f"too few for its clients' {needed} (client {k} ran out); build a larger dataset"
                )
            start, stop = queue[0]
            if taken and abs(total + stop - start - size) > abs(total - size):
                break  # this episode would overshoot more than stopping undershoots
            taken.append(queue.pop(0))
            total += stop - start
        source = datasets_by_level[level]
        index = np.concatenate([np.arange(start, stop) for start, stop in taken])
        arrays = {f: getattr(source, f)[index].copy() for f in DATASET_FIELDS}
        ends = np.cumsum([stop - start for start, stop in taken]) - 1
        unfinished = (arrays["terminals"][ends] == 0) & (arrays["timeouts"][ends] == 0)
        arrays["timeouts"][ends[unfinished]] = 1.0
        clients.append(TransitionDataset(**arrays))
    return clients


def write_partition(
    clients: Sequence[TransitionDataset],
    levels: Sequence[str],
    out_dir: str | Path,
    metadata: Mapping[str, Any] | None = None,
    replace: bool = True,
) -> Path:
    """``client_<k>.npz`` per client + ``manifest.json``, staged and renamed: an interrupted write leaves no
    partition that looks complete, and of two concurrent identical builds one copy stands."""
    out_dir = Path(out_dir)
    if len(clients) != len(levels):
        raise DatasetError(f"levels: {len(levels)} levels for {len(clients)} clients")
    with staged_directory(out_dir, replace=replace) as staging:
        entries = []
        for k, (client, level) in enumerate(zip(clients, levels)):
            client_file = client_dataset_path(staging, k)
            save_npz(client, client_file)
            returns = client.episode_returns()
            entries.append(
                {
                    "client": k,
                    "index": k,
                    "file": client_file.name,
                    "level": level,
                    "transitions": len(client),
                    "episodes": int(len(returns)),
                    "return_mean": float(returns.mean()),
                }
            )
        write_json(staging / PARTITION_MANIFEST, {**(metadata or {}), "num_clients": len(clients), "clients": entries})
    return out_dir


def read_partition_manifest(partition_dir: str | Path) -> dict:
    path = Path(partition_dir) / PARTITION_MANIFEST
    if not path.is_file():
        raise DatasetError(f"{path}: no partition manifest")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(manifest.get("clients"), list):
        raise DatasetError(f"{path}: missing field 'clients'")
    return manifest


def load_partition_client(partition_dir: str | Path, client: int) -> tuple[TransitionDataset, str]:
    """Client ``client``'s dataset and its level (from the manifest) in a :func:`write_partition` directory."""
    manifest = read_partition_manifest(partition_dir)
    entries = {entry.get("client"): entry for entry in manifest["clients"]}
    if client not in entries:
        raise DatasetError(
            f"{Path(partition_dir) / PARTITION_MANIFEST}: field 'clients' has no client {client} "
            f"(clients 0..{len(manifest['clients']) - 1})"
        )
    return load_npz(Path(partition_dir) / entries[client]["file"]), entries[client]["level"]


def client_level(client_file: str | Path) -> str | None:
    """A client's level from its partition's manifest (None when the file is not in a partition)."""
    client_file = Path(client_file)
    manifest_path = client_file.parent / PARTITION_MANIFEST
    if not manifest_path.is_file():
        return None
    for entry in read_partition_manifest(client_file.parent)["clients"]:
        if entry.get("file") == client_file.name:
            return entry.get("level")
    return None


def client_levels(partition_dir: str | Path) -> dict[str, str]:
    """Each client's level by :func:`client_name`, for reporting."""
    return {
        client_name(int(entry["index"])): str(entry["level"])
        for entry in read_partition_manifest(partition_dir)["clients"]
    }


def client_sizes(partition_dir: str | Path) -> dict[str, int]:
    """Each client's |D_i| by :func:`client_name`, where the manifest records it."""
    return {
        client_name(int(entry["index"])): int(entry["transitions"])
        for entry in read_partition_manifest(partition_dir)["clients"]
        if "transitions" in entry
    }
