"""Offline transition datasets: the one in-memory type every data source produces.

A client's private dataset D_i is a :class:`TransitionDataset`. On disk it is an
``.npz`` file with D4RL's key names, so files move freely between the project's
own builders, D4RL-style HDF5 exports and Minari conversions.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.files import write_with

DATASET_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")
FLAG_FIELDS = ("terminals", "timeouts")


class DatasetError(ValueError):
    """A dataset file is unusable; the message names the file and the field."""


@dataclass(frozen=True)
class TransitionDataset:
    """(s, a, r, s', terminal, timeout) rows; ``terminals`` marks true episode ends (d in the TD target),
    ``timeouts`` marks truncations, which are not terminal for bootstrapping."""

    observations: np.ndarray  # float32 [N, obs_dim]
    actions: np.ndarray  # float32 [N, act_dim]
    rewards: np.ndarray  # float32 [N]
    next_observations: np.ndarray  # float32 [N, obs_dim]
    terminals: np.ndarray  # float32 [N], 1.0 where the episode terminated
    timeouts: np.ndarray  # float32 [N], 1.0 where the episode was truncated

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def episode_returns(self) -> np.ndarray:
        """Return of every episode (a trailing unfinished episode counts as one)."""
        ends = np.flatnonzero((self.terminals > 0) | (self.timeouts > 0))
        if len(ends) == 0 or ends[-1] != len(self) - 1:
            ends = np.append(ends, len(self) - 1)
        starts = np.concatenate(([0], ends[:-1] + 1))
        cumulative = np.concatenate(([0.0], np.cumsum(self.rewards, dtype=np.float64)))
        return cumulative[ends + 1] - cumulative[starts]

    @staticmethod
    def concatenate(parts: list[TransitionDataset]) -> TransitionDataset:
        return TransitionDataset(**{f: np.concatenate([getattr(p, f) for p in parts]) for f in DATASET_FIELDS})


def validate(arrays: dict[str, np.ndarray], source: str) -> TransitionDataset:
    """Check keys, shapes and finiteness; raise one :class:`DatasetError` naming ``source`` and the field."""
    for field in DATASET_FIELDS:
        if field not in arrays:
            raise DatasetError(f"{source}: missing field '{field}' (expected fields: {', '.join(DATASET_FIELDS)})")
    n = len(arrays["rewards"])
    expected_ndim = {
        "observations": 2,
        "actions": 2,
        "next_observations": 2,
        "rewards": 1,
        "terminals": 1,
        "timeouts": 1,
    }
    for field, ndim in expected_ndim.items():
        value = np.asarray(arrays[field])
        if value.ndim != ndim:
            raise DatasetError(f"{source}: field '{field}' has shape {value.shape}, expected {ndim} dimension(s)")
        if value.shape[0] != n:
            raise DatasetError(f"{source}: field '{field}' has {value.shape[0]} rows but 'rewards' has {n}")
        check_real_numbers(value, field, source)
        if field in FLAG_FIELDS:
            check_flags(value, field, source)
    if n == 0:
        raise DatasetError(f"{source}: field 'rewards' is empty; a dataset needs at least one transition")
    if arrays["observations"].shape[1] != arrays["next_observations"].shape[1]:
        raise DatasetError(
            f"{source}: field 'next_observations' has width {arrays['next_observations'].shape[1]}, "
            f"expected {arrays['observations'].shape[1]} like 'observations'"
        )
    with np.errstate(over="ignore"):  # an overflow is the finiteness check's to report, not numpy's warning
        stored = {field: np.asarray(arrays[field], dtype=np.float32) for field in DATASET_FIELDS}
    for field, value in stored.items():  # in the stored dtype: float64 1e300 passes as float64, is inf as float32
        bad = np.flatnonzero(~np.isfinite(value.reshape(len(value), -1)).all(axis=1))
        if len(bad):
            original = np.asarray(arrays[field])[bad[0]]
            raise DatasetError(
                f"{source}: field '{field}' contains NaN or Inf as float32 (row {bad[0]}: "
                f"{np.array2string(np.asarray(original), threshold=6)})"
            )
    return TransitionDataset(**stored)


def check_real_numbers(value: np.ndarray, field: str, source: str) -> None:
    """Real numbers only: bool, integers or floats (complex, dates, strings and bytes are refused, not cast)."""
    if value.dtype.kind not in "biuf":
        raise DatasetError(
            f"{source}: field '{field}' has dtype {value.dtype}; expected real numbers (bool, integer or float)"
        )


def check_flags(value: np.ndarray, field: str, source: str) -> None:
    """``terminals`` / ``timeouts``: bool, or numbers that are all 0 or 1 (bytes b'False' would cast to True)."""
    check_real_numbers(value, field, source)
    if value.dtype.kind != "b":
        bad = np.flatnonzero((value != 0) & (value != 1))
        if len(bad) and not np.isfinite(value[bad[0]]):
            raise DatasetError(f"{source}: field '{field}' contains NaN or Inf (row {bad[0]})")
        if len(bad):
            raise DatasetError(
                f"{source}: field '{field}' holds {value[bad[0]].item()!r} at row {bad[0]}; a flag must be bool, 0 or 1"
            )


def check_action_bounds(dataset: TransitionDataset, low: np.ndarray, high: np.ndarray, source: str) -> None:
    """Every action inside the task's action space (to float32 rounding): outside it, no policy could act so."""
    slack = 1e-5 * np.maximum(1.0, np.abs(high - low))
    outside = (dataset.actions < low - slack) | (dataset.actions > high + slack)
    if outside.any():
        row, column = np.argwhere(outside)[0]
        raise DatasetError(
            f"{source}: field 'actions' holds {dataset.actions[row, column]:g} at row {row}, column "
            f"{column}, outside the task's action bounds [{low[column]:g}, {high[column]:g}]"
        )


def load_npz(path: str | Path) -> TransitionDataset:
    """Load and validate a dataset written by :func:`save_npz`."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        raise DatasetError(f"{path}: not a readable .npz dataset ({error})") from None
    return validate(arrays, str(path))


def save_npz(dataset: TransitionDataset, path: str | Path) -> None:
    """Write atomically: a crash half-way leaves no file that later looks valid."""
    write_with(path, lambda stream: np.savez(stream, **{f: getattr(dataset, f) for f in DATASET_FIELDS}))


def check_matches_model(dataset: TransitionDataset, obs_dim: int, action_dim: int, source: str) -> None:
    """The model the server federates fixes the widths; say which field of which file disagrees."""
    if dataset.obs_dim != obs_dim:
        raise DatasetError(
            f"{source}: field 'observations' has width {dataset.obs_dim}, the federated model expects {obs_dim}"
        )
    if dataset.action_dim != action_dim:
        raise DatasetError(
            f"{source}: field 'actions' has width {dataset.action_dim}, the federated model expects {action_dim}"
        )
