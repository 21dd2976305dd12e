"""Four scripted behaviour policies for the TurtleBot env, one per expertise level of the paper's
appendix ("Demonstration Data Collection"). The paper trained them with TRPO; scripted controllers
give the same four failure modes reproducibly and in milliseconds.

1. ``collides``: go-to-goal controller that ignores the LIDAR, so it drives through obstacles.
2. ``fixed-avoid``: a hard-coded detour around the midpoint of the start-goal segment (the one obstacle
   position it was tuned for), planned from the first observation and followed by dead reckoning; it never
   looks at the LIDAR, so it hits obstacles that sit on its detour.
3. ``partial-avoid``: the expert's avoidance, but it only sees the beams on its right side, so it steers
   clear of obstacles that show up on its right and drives into those on its left or straight ahead.
4. ``expert``: go-to-goal plus LIDAR avoidance that picks the smallest heading change that clears every
   LIDAR return by a safety margin.

Each policy acts from the observation only (plus internal state cleared by ``reset()``) and adds Gaussian
action noise from its generator so that datasets cover more than one trajectory per scene.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium
import numpy as np

from common.tasks.turtlebot.env import (
    BEAM_ANGLES,
    DISTANCE_SCALE,
    DT,
    LIDAR_RANGE,
    OMEGA_MAX,
    ROBOT_RADIUS,
    V_MAX,
    TurtleBotNavEnv,
    wrap_angle,
)

BEHAVIOUR_LEVELS = ("collides", "fixed-avoid", "partial-avoid", "expert")
ACTION_NOISE_STD = 0.2  # Gaussian noise on the [-1, 1] actions: wide enough that the data show the critic what
# steering away does (0.1 left FEDORA wandering for ~20 more rounds on seed 2)
HEADING_GAIN = 1.6  # 1/s, ω = gain · heading error (saturates at OMEGA_MAX); gain · DT = 0.8 < 1: no overshoot
CLEARANCE = ROBOT_RADIUS + 0.1  # m, how far the robot's centre keeps from every LIDAR return
DETOUR_LATERAL = 0.4  # m, fixed-avoid's detour waypoint sits this far left of the segment's midpoint
_CANDIDATES = np.linspace(-np.pi, np.pi, 73)[1:]  # heading offsets from the goal direction, 5 degrees apart


def decode_observation(observation: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(goal distance in m, heading error in rad, LIDAR range fractions) from an env observation."""
    observation = np.asarray(observation, dtype=np.float64)
    return float(observation[0] * DISTANCE_SCALE), math.atan2(observation[1], observation[2]), observation[3:]


def steer(heading_error: float, distance: float) -> tuple[float, float]:
    """(v, ω) that turn towards ``heading_error`` and drive forward when roughly facing it."""
    omega = max(-OMEGA_MAX, min(OMEGA_MAX, HEADING_GAIN * heading_error))
    v = V_MAX * max(0.0, math.cos(heading_error)) ** 4
    return min(v, distance / DT), omega


def to_action(v: float, omega: float) -> np.ndarray:
    """Inverse of :meth:`TurtleBotNavEnv.scale_action`."""
    return np.array([2.0 * v / V_MAX - 1.0, omega / OMEGA_MAX])


def avoidance_offset(
    heading_error: float, lidar: np.ndarray, beams: np.ndarray, previous_side: float, clearance: float = CLEARANCE
) -> float:
    """Heading offset from the goal direction that passes every LIDAR return in ``beams`` at ``clearance``.

    For a return at range r and angle φ from the goal direction, driving along offset ψ passes it at
    r·|sin(φ − ψ)| when it lies ahead (cos(φ − ψ) > 0), else at r. Feasible offsets keep that at least
    ``clearance``, or at least r for returns already closer than that (slide along, never closer); the smallest
    feasible offset wins, with a penalty for switching the side chosen at the previous step.
    """
    hits = beams[lidar[beams] < 1.0]
    if len(hits) == 0:
        return 0.0
    ranges = lidar[hits] * LIDAR_RANGE
    relative = BEAM_ANGLES[hits] - heading_error  # angles of the returns from the goal direction
    delta = relative[None, :] - _CANDIDATES[:, None]
    passing = np.where(np.cos(delta) > 0.0, ranges[None, :] * np.abs(np.sin(delta)), ranges[None, :])
    closest = passing.min(axis=1)
    cost = np.abs(_CANDIDATES) + np.where(np.sign(_CANDIDATES) == -previous_side, 0.5, 0.0)
    feasible = (passing >= np.minimum(clearance, ranges)[None, :] - 1e-9).all(axis=1)
    if not feasible.any():
        return float(_CANDIDATES[np.argmax(closest)])
    return float(_CANDIDATES[np.flatnonzero(feasible)[np.argmin(cost[feasible])]])


class BehaviourPolicy:
    """Callable observation -> action in [-1, 1]^2; ``reset()`` at the start of every episode."""

    level = ""

    def __init__(self, rng: np.random.Generator, noise_std: float = ACTION_NOISE_STD):
        self.rng = rng
        self.noise_std = noise_std
        self.reset()

    def reset(self) -> None:
        pass

    def command(self, observation: np.ndarray) -> tuple[float, float]:
        raise NotImplementedError

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        action = to_action(*self.command(observation))
        action = action + self.noise_std * self.rng.standard_normal(2)
        action = np.clip(action, -1.0, 1.0).astype(np.float32)
        self.executed(action)
        return action

    def executed(self, action: np.ndarray) -> None:
        """Hook: the action actually sent (after noise and clipping)."""


class GoToGoal(BehaviourPolicy):
    level = "collides"

    def command(self, observation: np.ndarray) -> tuple[float, float]:
        distance, heading_error, _ = decode_observation(observation)
        return steer(heading_error, distance)


class ReactiveAvoid(BehaviourPolicy):
    """Go-to-goal with :func:`avoidance_offset` over the beams in ``self.beams``."""

    level = "expert"
    beams = np.arange(len(BEAM_ANGLES))

    def reset(self) -> None:
        self.side = 0.0

    def command(self, observation: np.ndarray) -> tuple[float, float]:
        distance, heading_error, lidar = decode_observation(observation)
        offset = avoidance_offset(heading_error, lidar, self.beams, self.side)
        self.side = float(np.sign(offset))
        return steer(float(wrap_angle(heading_error + offset)), distance)


class RightSideAvoid(ReactiveAvoid):
    level = "partial-avoid"
    beams = np.flatnonzero((BEAM_ANGLES < 1e-6) & (BEAM_ANGLES > -np.pi + 1e-6))  # straight ahead and the right half


class FixedDetour(BehaviourPolicy):
    """Plans, from its first observation, start -> waypoint -> goal with the waypoint DETOUR_LATERAL to the
    left of the start-goal midpoint, and tracks its own pose by dead reckoning of the actions it sent."""

    level = "fixed-avoid"

    def reset(self) -> None:
        self.pose: np.ndarray | None = None  # (x, y, θ) in the frame of the robot's start pose; None: not planned
        self.goal = np.zeros(2)
        self.waypoint: np.ndarray | None = None

    def command(self, observation: np.ndarray) -> tuple[float, float]:
        distance, heading_error, _ = decode_observation(observation)
        if self.pose is None:
            self.pose = np.zeros(3)
            self.goal = distance * np.array([math.cos(heading_error), math.sin(heading_error)])
            along = self.goal / max(distance, 1e-9)
            self.waypoint = 0.5 * self.goal + DETOUR_LATERAL * np.array([-along[1], along[0]])
        # Head for the waypoint until the robot has passed the midpoint along the start-goal segment.
        if self.waypoint is not None and np.dot(self.pose[:2], self.goal) >= 0.5 * np.dot(self.goal, self.goal):
            self.waypoint = None
        if self.waypoint is None:
            return steer(heading_error, distance)
        to_waypoint = self.waypoint - self.pose[:2]
        target = float(wrap_angle(math.atan2(to_waypoint[1], to_waypoint[0]) - self.pose[2]))
        v, omega = steer(target, distance)
        return v, omega

    def executed(self, action: np.ndarray) -> None:
        assert self.pose is not None, "command() plans before the first action is executed"
        v, omega = TurtleBotNavEnv.scale_action(action)
        self.pose = TurtleBotNavEnv.kinematics(self.pose, v, omega)


_POLICIES: dict[str, type[BehaviourPolicy]] = {
    policy.level: policy for policy in (GoToGoal, FixedDetour, RightSideAvoid, ReactiveAvoid)
}


def make_behaviour(level: str, rng: np.random.Generator, noise_std: float = ACTION_NOISE_STD) -> BehaviourPolicy:
    if level not in _POLICIES:
        raise ValueError(f"behaviour level '{level}' is unknown; expected one of: {', '.join(BEHAVIOUR_LEVELS)}")
    return _POLICIES[level](rng, noise_std)


def run_episode(env: gymnasium.Env, policy: Callable[[np.ndarray], np.ndarray], **reset_kwargs: Any) -> dict:
    """One episode; returns return, length and the final info flags."""
    observation, info = env.reset(**reset_kwargs)
    if hasattr(policy, "reset"):
        policy.reset()
    total, steps, done = 0.0, 0, False
    while not done:
        observation, reward, terminated, truncated, info = env.step(policy(observation))
        total += float(reward)
        steps += 1
        done = terminated or truncated
    flags = {key: bool(info[key]) for key in ("is_success", "is_collision", "out_of_bounds")}
    return {"return": total, "length": steps, **flags}


def behaviour_stats(level: str, episodes: int = 100, seed: int = 0, **env_kwargs: Any) -> dict[str, float]:
    """Success rate, collision rate, out-of-bounds rate, mean return and mean length of one behaviour."""
    env = TurtleBotNavEnv(**env_kwargs)
    policy = make_behaviour(level, np.random.default_rng(seed))
    results = [run_episode(env, policy, seed=seed if i == 0 else None) for i in range(episodes)]
    return {
        "success_rate": float(np.mean([r["is_success"] for r in results])),
        "collision_rate": float(np.mean([r["is_collision"] for r in results])),
        "out_of_bounds_rate": float(np.mean([r["out_of_bounds"] for r in results])),
        "mean_return": float(np.mean([r["return"] for r in results])),
        "mean_length": float(np.mean([r["length"] for r in results])),
    }
