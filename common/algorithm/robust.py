"""Robust aggregation of packed vectors, composed with FEDORA's weights w_i (``robust_aggregation``).

* ``norm-clip``: each update u_i = theta_i - theta_fed is scaled to at most ``multiple`` times the round's
  median ||u_j||, then FEDORA's weighted average: theta_fed' = theta_fed + sum_i w_i clip(u_i). The weights
  are FEDORA's unchanged; what any client, whatever its weight, moves theta_fed by is at most
  ``multiple`` x median ||u_j||, and the median stays an honest client's norm while fewer than half lie.
* ``trimmed-mean`` and ``median``: coordinate-wise, as Flower's FedTrimmedAvg and FedMedian. In each
  coordinate the k lowest and k highest values are dropped *by count* (k = int(trim_fraction * n) for the
  trimmed mean, as Flower's ``_trim_mean``; k = (n - 1) // 2 for the median) and the values left are averaged
  with their FEDORA weights, renormalised. Why by count: w_i comes from the client's own J_i and |D_i|, which
  a liar chooses, so a trim by weight mass would be bought by inflating J_i; trimmed by count, k liars can
  never place a coordinate outside the range of the honest values in that coordinate. Why weights on what
  is left: among the values the trim keeps, FEDORA still prefers the clients whose policies look better.
  With equal weights both equal Flower's ``aggregate_trimmed_avg`` and ``aggregate_median`` (tested).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

ROBUST_AGGREGATIONS = ("none", "norm-clip", "trimmed-mean", "median")


def clip_to_median_norm(updates: np.ndarray, multiple: float) -> np.ndarray:
    """Updates (n, d) each scaled to a norm of at most ``multiple`` x their median norm (count median)."""
    norms = np.linalg.norm(updates, axis=1)
    bound = multiple * float(np.median(norms))
    scale = np.minimum(1.0, bound / np.maximum(norms, np.finfo(np.float64).tiny))
    return updates * scale[:, None]


def trimmed_weighted_mean(vectors: np.ndarray, weights: np.ndarray, cut: int) -> np.ndarray:
    """Per coordinate: drop the ``cut`` lowest and ``cut`` highest of the n values, average the rest with
    their weights renormalised (evenly where those weights underflowed to 0)."""
    count = len(vectors)
    if not 0 <= 2 * cut < count:
        raise ValueError(f"cannot cut {cut} values from each tail of {count}")
    order = np.argsort(vectors, axis=0, kind="stable")[cut : count - cut]
    kept = np.take_along_axis(vectors, order, axis=0)
    kept_weights = np.asarray(weights, dtype=np.float64)[order]
    totals = kept_weights.sum(axis=0)
    even = totals <= 0
    kept_weights = np.where(even[None, :], 1.0, kept_weights)
    return (kept * kept_weights).sum(axis=0) / np.where(even, count - 2 * cut, totals)


def median_cut(count: int) -> int:
    """How many values each tail loses so that the middle one (odd n) or two (even n) are left."""
    return (count - 1) // 2


def trim_cut(count: int, trim_fraction: float) -> int:
    """Flower's FedTrimmedAvg cut: int(beta * n) from each tail."""
    return int(trim_fraction * count)


def robust_average(
    vectors: Sequence[np.ndarray],
    weights: np.ndarray,
    reference: np.ndarray,
    rule: str,
    multiple: float = 2.0,
    trim_fraction: float = 0.2,
) -> np.ndarray:
    """theta_fed' from the replies ``vectors``, FEDORA's ``weights`` and this round's ``reference`` theta_fed
    under ``rule`` (one of ROBUST_AGGREGATIONS); float32 like the vectors, computed in float64."""
    stacked = np.stack([np.asarray(v, dtype=np.float64) for v in vectors])
    weights = np.asarray(weights, dtype=np.float64)
    if rule == "none":
        result = weights @ stacked
    elif rule == "norm-clip":
        base = np.asarray(reference, dtype=np.float64)
        result = base + weights @ clip_to_median_norm(stacked - base, multiple)
    elif rule == "trimmed-mean":
        result = trimmed_weighted_mean(stacked, weights, trim_cut(len(stacked), trim_fraction))
    elif rule == "median":
        result = trimmed_weighted_mean(stacked, weights, median_cut(len(stacked)))
    else:
        raise ValueError(f"unknown robust aggregation {rule!r}; expected one of {', '.join(ROBUST_AGGREGATIONS)}")
    return result.astype(np.float32)
