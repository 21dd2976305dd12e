"""Return-weighted sampling for TD3-BC_RB, the data-rebalancing baseline of the paper's appendix (Fig. 15).

Yue et al. (2023, "Harnessing mixed offline RL datasets via trajectory weighting"; the rebalancing line of
work the appendix cites) sample each transition with probability

    P(t) ∝ exp(Ĝ(τ_t) / α),   Ĝ = (G - G_min) / (G_max - G_min),

where G(τ_t) is the return of the episode t belongs to, so that batches from a mixed dataset lean towards its
better episodes without leaving its support. α is ``rebalance_temperature``: large α is uniform sampling.
"""

from __future__ import annotations

import numpy as np

from common.data.partitions import episode_bounds
from common.data.transitions import TransitionDataset


def return_weighted_probabilities(dataset: TransitionDataset, temperature: float) -> np.ndarray:
    """P(t) for every transition of ``dataset`` (sums to 1); one episode, or equal returns: uniform."""
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    bounds = episode_bounds(dataset)
    returns = dataset.episode_returns()
    lengths = np.array([stop - start for start, stop in bounds])
    spread = returns.max() - returns.min()
    normalized = (returns - returns.min()) / spread if spread > 0 else np.zeros_like(returns)
    logits = np.repeat(normalized / temperature, lengths)
    weights = np.exp(logits - logits.max())
    return weights / weights.sum()
