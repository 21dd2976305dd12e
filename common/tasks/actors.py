"""Committed behaviour actors: a plain ReLU MLP with a tanh output, saved as a torch payload.

The payload (``format`` :data:`ACTOR_FORMAT`) holds the network's shapes, its state dict and the
environment's action bounds, so a committed policy runs with torch alone (no RL library). A training
snapshot also holds ``log_std_head``, the Gaussian actor's log-std layer, so it can act as the learner did
(:class:`ExploringActor`). The training tools that write payloads live in ``fedora_tools``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import cast

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from common.data.transitions import DatasetError

ACTOR_FORMAT = "fedora-behaviour-actor-v1"
LOG_STD_RANGE = (-20.0, 2.0)  # sbx's SquashedGaussianActor clips the log-std to this


def action_bounds(space: gym.Space) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of a continuous action space: the actors here output a bounded vector, never a choice."""
    if not isinstance(space, gym.spaces.Box):
        raise DatasetError(f"action space {space}: expected a continuous box (gymnasium.spaces.Box)")
    return space.low, space.high


def build_actor_mlp(obs_dim: int, action_dim: int, hidden_sizes: tuple[int, ...] | list[int]) -> nn.Sequential:
    """The exported behaviour actor: ReLU MLP with a tanh output in [-1, 1] (TD3's deterministic actor)."""
    layers: list[nn.Module] = []
    width = obs_dim
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers += [nn.Linear(width, action_dim), nn.Tanh()]
    return nn.Sequential(*layers)


def actor_from_payload(payload: dict) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic ``obs batch [B, obs_dim] -> action batch [B, act_dim]`` from a committed-actor payload."""
    net = build_actor_mlp(payload["obs_dim"], payload["action_dim"], payload["hidden_sizes"])
    net.load_state_dict(payload["state_dict"])
    net.eval()
    low = np.asarray(payload["action_low"], dtype=np.float32)
    high = np.asarray(payload["action_high"], dtype=np.float32)

    def act(observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            squashed = net(torch.as_tensor(np.asarray(observations, dtype=np.float32))).numpy()
        return low + 0.5 * (squashed + 1.0) * (high - low)  # SB3's unscale_action

    return act


class ExploringActor:
    """A snapshot's stochastic policy: ``tanh(mean + std * noise)`` scaled to the action bounds."""

    def __init__(self, payload: dict, path: Path):
        if "log_std_head" not in payload:
            raise DatasetError(f"{path}: snapshot has no log_std_head (only the deterministic actor); cannot explore")
        net = build_actor_mlp(payload["obs_dim"], payload["action_dim"], payload["hidden_sizes"])
        net.load_state_dict(payload["state_dict"])
        self.features, self.mean = net[:-2], cast(nn.Linear, net[-2])  # [..., Linear, Tanh]: features, mean head
        self.log_std = torch.nn.Linear(self.mean.in_features, self.mean.out_features)
        self.log_std.load_state_dict(payload["log_std_head"])
        self.low = np.asarray(payload["action_low"], dtype=np.float32)
        self.high = np.asarray(payload["action_high"], dtype=np.float32)

    def __call__(self, observation: np.ndarray, noise: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            features = self.features(torch.as_tensor(observation, dtype=torch.float32)[None])
            mean = self.mean(features)[0].numpy()
            log_std = np.clip(self.log_std(features)[0].numpy(), *LOG_STD_RANGE)
        squashed = np.tanh(mean + np.exp(log_std) * noise)
        return self.low + 0.5 * (squashed + 1.0) * (self.high - self.low)
