"""How a round's usable replies become pi_fed and Q_fed under ``robust_aggregation`` or ``dp``.

Called by :meth:`common.runs.server.FederatedServer.aggregate`, the one place replies are averaged on
both engines. Plain FEDORA is the weighted average; robust aggregation composes with the weights
(common/algorithm/robust.py); DP clips, averages evenly and adds noise (common/algorithm/privacy.py).
Adaptive clipping's C lives in ``<run>/dp.json`` by round, so a resumed run clips as the whole one did.
"""

from __future__ import annotations

import json
import logging
import math
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np

from common.algorithm.aggregation import weighted_average
from common.algorithm.privacy import (
    count_noise_std,
    epsilon,
    next_clipping_norm,
    private_average,
    update_noise_multiplier,
)
from common.algorithm.report import ClientReport
from common.algorithm.robust import robust_average
from common.files import write_json
from common.runs.config import ExperimentConfig
from common.seeds import stable_seed

log = logging.getLogger("fedora.server")


class Aggregation:
    """The configured rule, with adaptive clipping's C for the next round."""

    def __init__(self, config: ExperimentConfig, run_dir: Path, completed_rounds: int) -> None:
        self.config = config
        self.path = run_dir / "dp.json"
        self.norms: dict[str, float] = json.loads(self.path.read_text()) if self.path.is_file() else {}
        self.clipping_norm = self.norms.get(str(completed_rounds), config.dp_clipping_norm)

    def combine(
        self,
        usable: list[ClientReport],
        actor_weights: np.ndarray,
        critic_weights: np.ndarray,
        actor_fed: np.ndarray,
        critic_fed: np.ndarray,
        server_round: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """pi_fed' and Q_fed' (Q_fed unchanged when the critic is not federated)."""
        config = self.config
        actors = [r.update.actor_vector for r in usable]
        critics = [r.update.critic_vector for r in usable]
        if config.dp != "none":
            return self.private(actors, critics, actor_fed, critic_fed, server_round)
        if config.robust_aggregation == "none":  # plain FEDORA, the exact sums it always had
            actor = weighted_average(actors, actor_weights)
            critic = weighted_average(critics, critic_weights) if config.federate_critic else critic_fed
            return actor, critic

        def robust(vectors: list[np.ndarray], weights: np.ndarray, reference: np.ndarray) -> np.ndarray:
            return robust_average(
                vectors, weights, reference, config.robust_aggregation, config.norm_clip_multiple, config.trim_fraction
            )

        critic = robust(critics, critic_weights, critic_fed) if config.federate_critic else critic_fed
        return robust(actors, actor_weights, actor_fed), critic

    def private(
        self,
        actors: list[np.ndarray],
        critics: list[np.ndarray],
        actor_fed: np.ndarray,
        critic_fed: np.ndarray,
        server_round: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """DP-FedAvg on the federated vectors as one update per client: [actor, critic] when the critic is
        federated, the actor alone when it stays local."""
        config, sampled = self.config, self.config.clients_per_round
        if len(actors) != sampled:
            log.warning(
                "dp: %d usable replies of %d sampled clients; the noise stays calibrated to %d",
                len(actors),
                sampled,
                sampled,
            )
        federate_critic = bool(config.federate_critic)
        reference = np.concatenate([actor_fed, critic_fed]) if federate_critic else np.asarray(actor_fed)
        updates = [
            (np.concatenate([a, c]) if federate_critic else np.asarray(a)) - reference for a, c in zip(actors, critics)
        ]
        rng = np.random.default_rng(stable_seed("dp-noise", config.seed, server_round))
        noise_multiplier = config.dp_noise_multiplier
        if config.dp == "adaptive":
            noise_multiplier = update_noise_multiplier(noise_multiplier, sampled, config.dp_clipped_count_stddev)
        used_norm = self.clipping_norm
        mean, unclipped = private_average(updates, used_norm, noise_multiplier, sampled, rng)
        if config.dp == "adaptive":
            stddev = count_noise_std(config.dp_noise_multiplier, sampled, config.dp_clipped_count_stddev)
            self.clipping_norm = next_clipping_norm(
                used_norm,
                float(rng.normal(unclipped, stddev)),
                len(updates),
                config.dp_target_quantile,
                config.dp_clip_lr,
            )
            self.norms[str(server_round)] = self.clipping_norm
            write_json(self.path, self.norms)
        released = (reference + mean).astype(np.float32)
        if not federate_critic:
            return released, critic_fed
        return released[: len(actor_fed)], released[len(actor_fed) :]


def privacy_summary(config: ExperimentConfig, rounds: int) -> dict[str, Any]:
    """The run's budget for summary.json: epsilon (None without noise: no guarantee) at delta after ``rounds``."""
    if config.dp == "none":
        return {}
    spent = epsilon(config.dp_noise_multiplier, rounds, config.num_clients, config.clients_per_round, config.dp_delta)
    return {
        "dp": {
            "epsilon": spent if math.isfinite(spent) else None,
            "delta": config.dp_delta,
            "noise_multiplier": config.dp_noise_multiplier,
            "clipping": config.dp,
            "rounds": rounds,
            "clients": config.num_clients,
            "sampled_per_round": config.clients_per_round,
            "accountant": f"dp-accounting {version('dp-accounting')} RDP, replace-one client-level DP"
            + (", sampled without replacement" if config.clients_per_round < config.num_clients else ""),
        }
    }
