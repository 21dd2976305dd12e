"""Built-in behaviour policies for gymnasium ``Pendulum-v1`` (observation cos th, sin th, th_dot; torque in [-2, 2]).

The expert pumps energy towards the upright equilibrium and balances with a PD
law near the top; the degraded one is the expert with a weak, noisy balance and
random actions a third of the time; random is uniform torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.tasks.base import BehaviourPolicy, Task

PENDULUM_LEVELS = ("expert", "degraded", "random")
MAX_TORQUE = 2.0
GRAVITY_TERM = 15.0  # 3 g / (2 l) with gymnasium's g = 10, l = 1


class PendulumBehaviour:
    """obs -> action in [-2, 2]; ``level`` sets the quality."""

    def __init__(self, level: str, rng: np.random.Generator) -> None:
        if level not in PENDULUM_LEVELS:
            raise ValueError(
                f"unknown Pendulum behaviour level {level!r}; expected one of {', '.join(PENDULUM_LEVELS)}"
            )
        self.level, self.rng = level, rng

    def reset(self) -> None:
        """Stateless policy; present for the common behaviour-policy interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        if self.level == "random":
            return self.rng.uniform(-MAX_TORQUE, MAX_TORQUE, size=1).astype(np.float32)
        if self.level == "degraded" and self.rng.random() < 1 / 3:
            return self.rng.uniform(-MAX_TORQUE, MAX_TORQUE, size=1).astype(np.float32)
        torque = swing_up_torque(observation, balance_gain=1.0 if self.level == "expert" else 0.35)
        if self.level == "degraded":
            torque += self.rng.normal(0.0, 0.5)
        else:
            torque += self.rng.normal(0.0, 0.1)  # a little exploration noise gives the data coverage
        return np.array([np.clip(torque, -MAX_TORQUE, MAX_TORQUE)], dtype=np.float32)


def swing_up_torque(observation: np.ndarray, balance_gain: float = 1.0) -> float:
    """Energy-shaping swing-up far from upright, PD balance near it (theta = 0 is upright)."""
    cos_theta, sin_theta, theta_dot = (float(v) for v in observation[:3])
    theta = math.atan2(sin_theta, cos_theta)
    if cos_theta > 0.85:
        return balance_gain * (-10.0 * theta - 2.0 * theta_dot)
    # H = th_dot^2 / 2 + 15 cos th is conserved without torque; upright at rest is H* = 15.
    energy = 0.5 * theta_dot**2 + GRAVITY_TERM * cos_theta
    direction = theta_dot if abs(theta_dot) > 1e-3 else 1.0
    return float(np.clip(0.5 * (GRAVITY_TERM - energy) * np.sign(direction) * 2.0, -MAX_TORQUE, MAX_TORQUE))


@dataclass(frozen=True)
class PendulumTask(Task):
    def make_behaviour(self, level: str, rng: np.random.Generator) -> BehaviourPolicy:
        return PendulumBehaviour(level, rng)


PENDULUM = PendulumTask("pendulum", "Pendulum-v1", PENDULUM_LEVELS, expert_level="expert", random_level="random")
