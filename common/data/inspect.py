"""``fedora data inspect``: a readable summary of any dataset source or partition."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from common.data.formats import load_source
from common.data.partitions import client_level, is_partition, read_partition_manifest
from common.data.transitions import TransitionDataset, load_npz


def summarize(dataset: TransitionDataset) -> dict:
    returns = dataset.episode_returns()
    return {
        "episodes": int(len(returns)),
        "transitions": len(dataset),
        "return_mean": float(returns.mean()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "obs_dim": dataset.obs_dim,
        "action_dim": dataset.action_dim,
        "terminals": int((dataset.terminals > 0).sum()),
        "timeouts": int((dataset.timeouts > 0).sum()),
    }


def _format_summary(name: str, summary: dict, level: str | None) -> str:
    return (
        f"{name}: level {level or 'unknown'}, {summary['episodes']} episodes, {summary['transitions']} transitions, "
        f"return mean {summary['return_mean']:.1f} (min {summary['return_min']:.1f}, max {summary['return_max']:.1f}), "
        f"obs dim {summary['obs_dim']}, action dim {summary['action_dim']}, "
        f"{summary['terminals']} terminations, {summary['timeouts']} truncations"
    )


def inspect_source(source: str | Path, known_levels: Sequence[str] = ()) -> str:
    """A human-readable summary of a source; a partition directory lists every client with its level."""
    path = Path(source)
    if path.is_dir() and is_partition(path):
        manifest = read_partition_manifest(path)
        lines = [
            f"{path}: partition of {manifest.get('env_id', '?')}, {len(manifest['clients'])} clients, "
            f"spec {manifest.get('spec')}"
        ]
        for entry in manifest["clients"]:
            lines.append(
                "  " + _format_summary(entry["file"], summarize(load_npz(path / entry["file"])), entry.get("level"))
            )
        return "\n".join(lines)
    level = client_level(path) if str(source).endswith(".npz") else None
    if level is None:
        level = level_from_name(str(source), known_levels)
    return _format_summary(str(source), summarize(load_source(source)), level)


def level_from_name(source: str, known_levels: Sequence[str]) -> str | None:
    """The level a dataset's name states: ``fedora/hopper/expert-v0``, ``hopper-medium-replay-v2.hdf5`` ..."""
    name = re.sub(r"\.(hdf5|h5)$", "", source.rstrip("/").split("/")[-1])
    name = re.sub(r"-v\d+$", "", name)
    name = name.lower()
    for level in sorted(known_levels, key=len, reverse=True):  # medium-replay before medium
        if name == level or name.endswith(f"-{level}"):
            return level
    return None
