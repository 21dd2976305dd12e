"""Attack simulation for experiments (``attack``): the clients named by ``attack_clients`` poison their reply.

Applied where a client's reply is made (the batched engine and the Flower client), to what it trained:

* ``scale``: the update u = theta_i - theta_fed times ``attack_scale`` (for the actor and the critic);
* ``sign-flip``: -u;
* ``random``: a random direction with the honest ||u||, from a generator seeded by the experiment seed, the
  round and the client, so a seed replays the same attack on either engine;
* ``attack_policy_value`` (with any of them, or alone with ``attack: none``): the J_i reported instead of
  the measured one, to buy weight in w_i ∝ |D_i| exp(beta J_i).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from common.algorithm.report import LocalUpdate
from common.data.partitions import client_name
from common.runs.config import ATTACKS, ExperimentConfig
from common.seeds import stable_seed


def attackers(config: ExperimentConfig) -> set[str]:
    return {client_name(index) for index in config.attack_clients}


def poisoned_vector(
    kind: str, vector: np.ndarray, federated: np.ndarray, factor: float, rng: np.random.Generator
) -> np.ndarray:
    """What an attacker sends instead of ``vector``, given the round's federated vector."""
    if kind == "none":
        return vector
    update = np.asarray(vector, dtype=np.float64) - federated
    if kind == "scale":
        update = factor * update
    elif kind == "sign-flip":
        update = -update
    elif kind == "random":
        direction = rng.standard_normal(update.shape)
        update = direction * (np.linalg.norm(update) / np.linalg.norm(direction))
    else:
        raise ValueError(f"unknown attack {kind!r}; expected one of {', '.join(ATTACKS)}")
    return (federated + update).astype(np.float32)


def attacked_update(
    config: ExperimentConfig,
    name: str,
    server_round: int,
    update: LocalUpdate,
    federated_actor: np.ndarray,
    federated_critic: np.ndarray,
) -> LocalUpdate:
    """``update`` as client ``name`` sends it in ``server_round``: unchanged unless it is an attacker."""
    if name not in attackers(config):
        return update
    rng = np.random.default_rng(stable_seed("attack", config.seed, server_round, name))
    actor = poisoned_vector(config.attack, update.actor_vector, federated_actor, config.attack_scale, rng)
    critic = poisoned_vector(config.attack, update.critic_vector, federated_critic, config.attack_scale, rng)
    metrics = update.metrics
    if config.attack_policy_value is not None:
        metrics = dataclasses.replace(metrics, policy_value=config.attack_policy_value)
    return LocalUpdate(actor, critic, metrics)
