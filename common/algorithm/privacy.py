"""Client-level differential privacy of the federated vectors (``dp``): DP-FedAvg with Gaussian noise.

The math of Flower's central-DP wrappers (``DifferentialPrivacyServerSideFixedClipping`` and
``...AdaptiveClipping``, after McMahan et al. 2018 and Andrew et al. 2021), on FEDORA's packed vectors:
each reply's update u_i = theta_i - theta_fed (actor and, when federated, critic: one vector, one norm) is
clipped to C, the clipped updates are averaged with equal weights 1/m, and N(0, (z C / m)^2) noise is added
to every coordinate, m being the clients sampled in the round. Adaptive clipping moves C geometrically
towards the ``target_quantile`` of the update norms from a noised count of the updates at or below C, as
Andrew et al. do. There it differs from Flower 1.42, whose wrappers count the clipped updates instead and so
drive C away from the quantile (:func:`next_clipping_norm`). Tests check every other function against
Flower's own on the same inputs.

J_i and |D_i| are *left out of the weights*: the noise is calibrated to equal weights, and a weight from a
client's own J_i or |D_i| would let one client's data move the average by more than C / m. They still
travel to the (trusted) server, which records them; nothing released (pi_fed, Q_fed) depends on them.

Budget: replace-one client-level DP (the number of clients is public). Replacing one client moves the sum of
clipped updates by up to 2C, so the accountant sees the noise multiplier z / 2 per round, sampled without
replacement m of N (Wang, Balle & Kasiviswanathan 2019), composed over the rounds by dp-accounting's RDP
accountant. For adaptive clipping, z is the effective multiplier of update and count together (Andrew et al.,
Thm. 1), as in Flower: the update's own noise is raised to make room for the count's.
"""

from __future__ import annotations

import math

import numpy as np

DP_MODES = ("none", "fixed", "adaptive")


def clip_update(update: np.ndarray, clipping_norm: float) -> tuple[np.ndarray, bool]:
    """``update`` scaled to norm at most C (Flower's FlatClip), and whether it was scaled down (the norm bit)."""
    norm = float(np.linalg.norm(update))
    scale = min(1.0, clipping_norm / norm) if norm > 0 else 1.0
    return update * scale, scale < 1.0


def noise_std(noise_multiplier: float, clipping_norm: float, sampled_clients: int) -> float:
    """sigma = z C / m of the noise on each coordinate of the average (Flower's ``compute_stdv``)."""
    return noise_multiplier * clipping_norm / sampled_clients


def count_noise_std(noise_multiplier: float, sampled_clients: int, clipped_count_stddev: float | None) -> float:
    """sigma_b of the noise on the count of unclipped updates; unset: m / 20 with noise, 0 without (Flower's)."""
    if clipped_count_stddev is not None:
        return clipped_count_stddev
    return sampled_clients / 20 if noise_multiplier > 0 else 0.0


def update_noise_multiplier(noise_multiplier: float, sampled_clients: int, clipped_count_stddev: float | None) -> float:
    """Adaptive clipping: the update's own multiplier z_u, (z^-2 - (2 sigma_b)^-2)^-1/2, so that update and
    count together have the effective multiplier z (Flower's ``compute_adaptive_noise_params``)."""
    if noise_multiplier == 0:
        return 0.0
    sigma_b = count_noise_std(noise_multiplier, sampled_clients, clipped_count_stddev)
    if noise_multiplier >= 2 * sigma_b:
        raise ValueError(
            f"noise multiplier {noise_multiplier} needs a clipped-count stddev above "
            f"{noise_multiplier / 2} (got {sigma_b})"
        )
    return (noise_multiplier**-2 - (2 * sigma_b) ** -2) ** -0.5


def next_clipping_norm(
    clipping_norm: float, noised_unclipped_count: float, replies: int, target_quantile: float, learning_rate: float
) -> float:
    """C <- C exp(-lr (b - gamma)), b the noised fraction of updates at or below C: Andrew et al. (2021), as TF
    Privacy's ``QuantileEstimatorQuery``, so C tracks the gamma-quantile of the update norms. Flower 1.42's
    adaptive-clipping wrappers put the clipped fraction where b goes, which moves C away from the quantile: from
    below every norm, C shrinks by exp(-lr gamma) a round towards 0 (docs/robustness.md)."""
    return clipping_norm * math.exp(-learning_rate * (noised_unclipped_count / replies - target_quantile))


def private_average(
    updates: list[np.ndarray],
    clipping_norm: float,
    noise_multiplier: float,
    sampled_clients: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, int]:
    """The DP average update: mean of the updates clipped to C, plus N(0, (z C / m)^2) per coordinate (as
    Flower's wrapper: the mean is over the replies, the noise over the m sampled). Returns it and how many
    updates were at or below C (left unclipped), the count adaptive clipping moves C by."""
    clipped = [clip_update(np.asarray(update, dtype=np.float64), clipping_norm) for update in updates]
    mean = np.mean([update for update, _ in clipped], axis=0)
    noise = rng.normal(0.0, noise_std(noise_multiplier, clipping_norm, sampled_clients), mean.shape)
    return mean + noise, sum(not scaled for _, scaled in clipped)


def epsilon(noise_multiplier: float, rounds: int, num_clients: int, sampled_clients: int, delta: float) -> float:
    """epsilon at ``delta`` after ``rounds`` rounds (replace-one, m of N sampled without replacement); inf
    without noise."""
    if noise_multiplier == 0:
        return math.inf
    if rounds == 0:
        return 0.0
    import dp_accounting  # with scipy, seconds to import: only runs with DP pay it

    gaussian = dp_accounting.GaussianDpEvent(noise_multiplier / 2)  # replace-one: the sum moves by up to 2C
    event = (
        gaussian
        if sampled_clients >= num_clients
        else dp_accounting.SampledWithoutReplacementDpEvent(num_clients, sampled_clients, gaussian)
    )
    accountant = dp_accounting.rdp.RdpAccountant(neighboring_relation=dp_accounting.NeighboringRelation.REPLACE_ONE)
    accountant.compose(event, rounds)
    return float(accountant.get_epsilon(delta))
