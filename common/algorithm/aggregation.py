"""The server's rule: maximum-entropy client weights and the weighted average of packed vectors.

w_i = |D_i| exp(beta J_i) / sum_j |D_j| exp(beta J_j)   (paper, eq. p_FedAvg),
computed as a softmax of beta J_i + log |D_i| so that J = 1e6 does not overflow.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def client_weights(policy_values: Sequence[float], dataset_sizes: Sequence[int], temperature: float,
                   weighting: str = "fedora") -> np.ndarray:
    """Weights over the clients of one round; ``weighting`` picks FEDORA's rule or a FedAvg baseline."""
    sizes = np.asarray(dataset_sizes, dtype=np.float64)
    if len(sizes) == 0:
        raise ValueError("no clients to weight")
    if np.any(sizes <= 0):
        raise ValueError(f"dataset sizes must be positive, got {sizes.tolist()}")
    if weighting == "uniform":
        return np.full(len(sizes), 1.0 / len(sizes))
    if weighting == "dataset-size":
        return sizes / sizes.sum()
    if weighting != "fedora":
        raise ValueError(f"unknown weighting {weighting!r}; expected fedora, dataset-size or uniform")
    logits = temperature * np.asarray(policy_values, dtype=np.float64) + np.log(sizes)
    logits -= logits.max()  # log-sum-exp shift: the largest term becomes exp(0)
    unnormalised = np.exp(logits)
    return unnormalised / unnormalised.sum()


def weighted_average(vectors: Sequence[np.ndarray], weights: np.ndarray) -> np.ndarray:
    """sum_i w_i theta_i on packed float32 vectors (accumulated in float64)."""
    if len(vectors) != len(weights):
        raise ValueError(f"{len(vectors)} vectors but {len(weights)} weights")
    total = np.zeros_like(vectors[0], dtype=np.float64)
    for vector, weight in zip(vectors, weights):
        total += weight * vector
    return total.astype(np.float32)


def weight_entropy(weights: np.ndarray) -> float:
    """Shannon entropy of the weights, in nats: log N when uniform, 0 when one client has it all."""
    positive = weights[weights > 0]
    return float(-(positive * np.log(positive)).sum())


def clip_to_robust_band(policy_values: Sequence[float], band: float) -> np.ndarray:
    """J_i clipped to median ± band · MAD of the round: one client's claim cannot move far from the crowd.

    MAD is the median absolute deviation, scaled by 1.4826 so it estimates a standard deviation.
    """
    values = np.asarray(policy_values, dtype=np.float64)
    median = np.median(values)
    spread = 1.4826 * np.median(np.abs(values - median))
    return np.clip(values, median - band * spread, median + band * spread)


def cap_weights(weights: np.ndarray, cap: float) -> np.ndarray:
    """No client above ``cap``: the excess goes to the others in proportion to their weights (water-filling)."""
    weights = np.asarray(weights, dtype=np.float64)
    if cap >= 1.0:
        return weights
    if cap * len(weights) < 1.0:  # infeasible: the most even split there is
        return np.full(len(weights), 1.0 / len(weights))
    capped = np.zeros(len(weights), dtype=bool)
    for _ in range(len(weights)):
        free_mass = 1.0 - cap * capped.sum()
        free = weights * ~capped
        if free.sum() <= 0:
            break
        scaled = np.where(capped, cap, free * free_mass / free.sum())
        over = (scaled > cap + 1e-12) & ~capped
        if not over.any():
            return scaled
        capped |= over
    return np.where(capped, cap, weights)
