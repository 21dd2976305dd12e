"""The server's rule: maximum-entropy client weights and the weighted average of packed vectors.

w_i = |D_i| exp(beta J_i) / sum_j |D_j| exp(beta J_j)   (paper, eq. p_FedAvg),
computed as a softmax of beta J_i + log |D_i| so that J = 1e6 does not overflow. The appendix's
reward-based alternatives (Fig. 16) weight by each dataset's mean reward R_i instead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


def client_weights(
    policy_values: Sequence[float],
    dataset_sizes: ArrayLike,
    temperature: float,
    weighting: str = "fedora",
    guard_band: float | None = None,
    mean_rewards: Sequence[float] | None = None,
) -> np.ndarray:
    """Weights over the clients of one round; ``weighting`` picks FEDORA's rule, a FedAvg baseline or a
    reward-based rule (``mean_rewards``: each client's R_i).

    ``guard_band`` (nats) bounds what a client's self-reported J_i can buy: beta J_i is clipped to the
    round's median ± band, so that no client's weight exceeds e^(2 band) times another's of the same size,
    whatever the scale of J.
    """
    sizes = np.asarray(dataset_sizes, dtype=np.float64)
    if len(sizes) == 0:
        raise ValueError("no clients to weight")
    if not np.all(np.isfinite(sizes)) or np.any(sizes <= 0):
        raise ValueError(f"dataset sizes must be positive and finite, got {sizes.tolist()}")
    if weighting == "uniform":
        return np.full(len(sizes), 1.0 / len(sizes))
    if weighting == "dataset-size":
        return sizes / sizes.sum()
    if weighting in ("reward-average", "reward-normalized"):
        if mean_rewards is None or len(mean_rewards) != len(sizes):
            raise ValueError(f"weighting {weighting!r} needs one mean reward per client")
        return reward_weights(np.asarray(mean_rewards, dtype=np.float64), weighting)
    if weighting != "fedora":
        raise ValueError(
            f"unknown weighting {weighting!r}; expected fedora, dataset-size, uniform, "
            "reward-average or reward-normalized"
        )
    scores = temperature * np.asarray(policy_values, dtype=np.float64)
    if guard_band is not None:
        scores = clip_to_median_band(scores, guard_band)
    logits = scores + np.log(sizes)
    logits -= logits.max()  # log-sum-exp shift: the largest term becomes exp(0)
    unnormalised = np.exp(logits)
    return unnormalised / unnormalised.sum()


def reward_weights(mean_rewards: np.ndarray, weighting: str) -> np.ndarray:
    """FEDORA_RAvg: w_i = R_i / sum_k R_k (defined for positive R only). FEDORA_RC (after Yue et al. 2022):
    w_i ∝ (R_i - R_min) / (R_max - R_min) over the round's clients, so the lowest gets 0; equal R: uniform."""
    if not np.all(np.isfinite(mean_rewards)):
        raise ValueError(f"mean rewards must be finite, got {mean_rewards.tolist()}")
    if weighting == "reward-average":
        if np.any(mean_rewards <= 0):
            raise ValueError(f"weighting 'reward-average' needs positive mean rewards, got {mean_rewards.tolist()}")
        return mean_rewards / mean_rewards.sum()
    spread = mean_rewards.max() - mean_rewards.min()
    if not spread > 0:
        return np.full(len(mean_rewards), 1.0 / len(mean_rewards))
    scaled = (mean_rewards - mean_rewards.min()) / spread
    return scaled / scaled.sum()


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
    # Where one client holds it all, -(1 * log 1) is -0.0 (printed "-0.00") and rounding can leave a tiny negative.
    return max(0.0, float(-(positive * np.log(positive)).sum()))


def clip_to_median_band(values: ArrayLike, band: float) -> np.ndarray:
    """``values`` clipped to the median ± ``band``: one client's claim cannot move far from the crowd's."""
    values = np.asarray(values, dtype=np.float64)
    median = float(np.median(values))
    return np.clip(values, median - band, median + band)


def clip_sizes(dataset_sizes: ArrayLike, ratio: float) -> np.ndarray:
    """|D_i| clipped to ``ratio`` times the lower median of the round's sizes: a client claiming 1e12
    transitions counts as ``ratio`` typical clients at most (with two clients, the smaller one is the median)."""
    sizes = np.asarray(dataset_sizes, dtype=np.float64)
    lower_median = float(np.sort(sizes)[(len(sizes) - 1) // 2])
    return np.minimum(sizes, ratio * lower_median)


def cap_weights(weights: np.ndarray, cap: float) -> np.ndarray:
    """No client above ``cap``: the excess goes to the others in proportion to their weights (water-filling),
    or evenly when theirs are all zero (they underflowed). The result always sums to 1; with fewer than
    1 / cap clients no split meets the cap and the most even one is returned."""
    weights = np.asarray(weights, dtype=np.float64)
    count = len(weights)
    if cap >= 1.0:
        return weights
    if cap * count < 1.0:
        return np.full(count, 1.0 / count)
    capped = np.zeros(count, dtype=bool)
    scaled = weights
    for _ in range(count):
        free_mass = 1.0 - cap * capped.sum()
        free = np.where(capped, 0.0, weights)
        # normalize before scaling: free * free_mass underflows to 0 when the free weights are subnormal
        share = free / free.sum() if free.sum() > 0 else free
        if not np.isclose(share.sum(), 1.0):  # all zero, or lost to underflow: split evenly
            share = np.where(capped, 0.0, 1.0 / max(int((~capped).sum()), 1))
        scaled = np.where(capped, cap, share * free_mass)
        over = (scaled > cap) & ~capped
        if not over.any():
            break
        capped |= over
    return scaled / scaled.sum()  # exact to rounding: sum_capped cap + free_mass = 1
