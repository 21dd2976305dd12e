"""Federated state normalization: s -> (s - mean) / std with one mean and std for every client.

TD3-BC (Fujimoto & Gu 2021) normalizes states with its dataset's mean and std (std + 1e-3), on observations and
next observations, and the evaluated policy sees (s - mean) / std. In a federation each client reports only the
per-dimension count, sum and sum of squares of its observations (:class:`ObservationMoments`); no row leaves it.
The server pools them (:func:`pooled`) so the averaged actor sees the same inputs on every client.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from common.data.transitions import TransitionDataset

STD_EPSILON = 1e-3  # TD3-BC's: keeps a constant dimension from dividing by zero
MAX_HEADER_BYTES = 4096  # an .npy header is at most this; a longer blob is refused before it is parsed
STATE_NORMALIZATIONS = ("none", "federated")


class MomentsError(ValueError):
    """A client's moments are unusable; the message says why."""


@dataclass(frozen=True)
class ObservationMoments:
    """What one client reports: its number of observations and their per-dimension sum and sum of squares."""

    count: int
    total: np.ndarray  # float64 [obs_dim]: sum of s
    total_squares: np.ndarray  # float64 [obs_dim]: sum of s^2

    @classmethod
    def of(cls, dataset: TransitionDataset) -> ObservationMoments:
        observations = dataset.observations.astype(np.float64)
        return cls(len(dataset), observations.sum(axis=0), np.square(observations).sum(axis=0))

    def to_npy(self) -> bytes:
        """[count, sums..., sums of squares...] as float64 ``.npy`` bytes (a Flower Scalar)."""
        stream = io.BytesIO()
        np.save(stream, np.concatenate(([float(self.count)], self.total, self.total_squares)), allow_pickle=False)
        return stream.getvalue()

    @classmethod
    def from_npy(cls, blob: object, obs_dim: int) -> ObservationMoments:
        """A client's reply, checked: float64 of width 2 obs_dim + 1, finite, a positive whole count and sums of
        squares that are not negative. Raises :class:`MomentsError` naming what is wrong."""
        width = 2 * obs_dim + 1
        if not isinstance(blob, bytes):
            raise MomentsError(f"not bytes but {type(blob).__name__}")
        if len(blob) > MAX_HEADER_BYTES + 8 * width:
            raise MomentsError(f"{len(blob)} bytes, more than {width} float64 values need")
        try:
            vector = np.load(io.BytesIO(blob), allow_pickle=False)
        except (ValueError, OSError, EOFError) as error:
            raise MomentsError(f"not an .npy array ({' '.join(str(error).split())[:120]})") from None
        if vector.dtype != np.float64 or vector.shape != (width,):
            raise MomentsError(f"{vector.dtype} of shape {vector.shape}, expected float64 of shape ({width},)")
        if not np.all(np.isfinite(vector)):
            raise MomentsError("contains NaN or Inf")
        count, total, total_squares = vector[0], vector[1 : obs_dim + 1], vector[obs_dim + 1 :]
        if count < 1 or count != int(count):
            raise MomentsError(f"count {count:g} is not a positive whole number")
        if np.any(total_squares < 0):
            raise MomentsError("a sum of squares is negative")
        return cls(int(count), total.copy(), total_squares.copy())


@dataclass(frozen=True)
class StateNormalization:
    """The federation's mean and std; every client trains on, and the exported policy acts on, (s - mean) / std."""

    mean: np.ndarray  # float64 [obs_dim]
    std: np.ndarray  # float64 [obs_dim], already + STD_EPSILON

    def apply(self, observations: np.ndarray) -> np.ndarray:
        return ((np.asarray(observations, dtype=np.float64) - self.mean) / self.std).astype(np.float32)

    def dataset(self, dataset: TransitionDataset) -> TransitionDataset:
        """``dataset`` with its observations and next observations normalized (TD3-BC normalizes both)."""
        return TransitionDataset(
            self.apply(dataset.observations),
            dataset.actions,
            dataset.rewards,
            self.apply(dataset.next_observations),
            dataset.terminals,
            dataset.timeouts,
        )

    def to_wire(self) -> tuple[str, str]:
        """Mean and std as comma-joined floats (``repr`` round-trips a float64 exactly), for a fit config."""
        return _joined(self.mean), _joined(self.std)

    @classmethod
    def from_wire(cls, mean: object, std: object, obs_dim: int) -> StateNormalization:
        """The server's mean and std from a fit config; raises :class:`MomentsError` unless both are ``obs_dim``
        finite floats and every std is positive."""
        try:
            values = [np.array([float(v) for v in str(text).split(",")], dtype=np.float64) for text in (mean, std)]
        except ValueError:
            raise MomentsError("observation mean and std are not comma-separated numbers") from None
        if any(v.shape != (obs_dim,) for v in values) or not all(np.all(np.isfinite(v)) for v in values):
            raise MomentsError(f"observation mean and std are not {obs_dim} finite numbers each")
        if np.any(values[1] <= 0):
            raise MomentsError("an observation std is not positive")
        return cls(values[0], values[1])


def _joined(values: np.ndarray) -> str:
    return ",".join(repr(float(v)) for v in values)


def pooled(moments: Sequence[ObservationMoments]) -> StateNormalization:
    """The mean and std over every client's observations together: mean = sum s / n,
    std = sqrt(max(sum s^2 / n - mean^2, 0)) + 1e-3 (the population std, as numpy's and TD3-BC's)."""
    if not moments:
        raise MomentsError("no client's moments to pool")
    count = sum(m.count for m in moments)
    mean = np.sum([m.total for m in moments], axis=0) / count
    variance = np.sum([m.total_squares for m in moments], axis=0) / count - np.square(mean)
    return StateNormalization(mean, np.sqrt(np.maximum(variance, 0.0)) + STD_EPSILON)
