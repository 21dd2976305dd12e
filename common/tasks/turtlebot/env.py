"""The paper's TurtleBot waypoint-navigation simulator (appendix "Simulator Design") as a gymnasium env.

First-order differential-drive kinematics, a LIDAR simulated with Bresenham's line algorithm on an
occupancy grid around the robot, and the appendix's piecewise reward. Pure numpy, ~5000 steps/s on one core.

Conventions (all documented here once):

* Pose ``(x, y, θ)`` in metres / radians, θ measured from the world x-axis, wrapped to (−π, π]
  by :func:`wrap_angle`.
* Action: a symmetric Box ``[-1, 1]^2`` (what a tanh actor outputs), scaled by the env to the
  TurtleBot3 Burger limits: ``v = (a0 + 1) / 2 · V_MAX`` in ``[0, V_MAX]`` (no reversing: the
  behaviour policies never reverse and a forward-only robot keeps the task simple) and
  ``ω = a1 · OMEGA_MAX`` in ``[-OMEGA_MAX, OMEGA_MAX]``.
* Observation (float32, ``3 + N_BEAMS``): ``[d / DISTANCE_SCALE, sin(h.e.), cos(h.e.), lidar / max_count]``
  where ``d`` is the distance to the goal and ``h.e.`` the wrapped heading error to the goal (positive:
  goal to the left). The LIDAR part is each beam's free-cell count divided by that beam's maximum count,
  so 1.0 means "nothing within range" and the values are fractions of ``LIDAR_RANGE``. Beam ``i`` points
  at ``BEAM_ANGLES[i]`` in the robot frame (0 = straight ahead, counter-clockwise positive).
* Time step ``Δt = DT = 0.5 s`` (at most 11 cm and 1.42 rad a step) and ``MAX_EPISODE_STEPS = 50`` (25 s, as
  before). It was 0.25 s / 100 steps; halving the number of decisions per episode doubles the episodes in each
  client's 300 transitions (an expert episode is ~16 steps) and lets the -100 collision reward reach the states
  that must turn away from the obstacle in half as many TD backups. With 0.25 s, FEDORA (and centralized
  TD3-BC on the same data) wandered until timeouts for most of a 60-round budget. The reward is unchanged.
* Grid cells: cell ``(i, j)`` covers ``[i·c, (i+1)·c) × [j·c, (j+1)·c)`` for cell size ``c``; grids
  are indexed ``grid[i, j]`` (x first), matching :func:`bresenham`'s ``(x, y)`` tuples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

# --- TurtleBot3 Burger physical limits (ROBOTIS e-Manual specification) ---
V_MAX = 0.22  # m/s, maximum linear velocity
OMEGA_MAX = 2.84  # rad/s, maximum angular velocity
ROBOT_RADIUS = 0.105  # m, radius of the circle around the 138 x 178 mm footprint (collision body)

# --- simulator ---
DT = 0.5  # s, time discretisation Δt: at most 11 cm and 1.42 rad per step (see the module docstring)
MAX_EPISODE_STEPS = 50  # step limit (truncation), 25 s; an expert episode takes about 16 steps on average
GOAL_THRESHOLD = 0.1  # m, the appendix's thresh: success when |x - x_g| <= thresh and |y - y_g| <= thresh
BOUNDARY_MARGIN = 1.0  # m, the boundary grid extends this far beyond the start and the goal
DISTANCE_SCALE = 2.0  # m, divides the goal distance in the observation

# --- LIDAR ---
N_BEAMS = 16  # beams evenly spaced over 360 degrees
BEAM_ANGLES = np.arange(N_BEAMS) * (2.0 * np.pi / N_BEAMS)  # robot frame, CCW from straight ahead
BEAM_ANGLES = np.where(BEAM_ANGLES > np.pi, BEAM_ANGLES - 2.0 * np.pi, BEAM_ANGLES)  # in (−π, π]
CELL_SIZE = 0.05  # m, occupancy-grid resolution
LIDAR_RANGE = 1.0  # m, maximum range
LIDAR_RANGE_CELLS = int(round(LIDAR_RANGE / CELL_SIZE))

# --- reward ---
REWARD_GOAL = 100.0
REWARD_OUT_OF_BOUNDS = -10.0
REWARD_COLLISION = -100.0
# The raw Σ lidar (up to 16 x 20 counts) would dwarf the +100 goal reward after a few steps and pay the
# robot to dawdle; we use the per-beam fractions of the range, averaged, times this weight (<= 0.5 a step).
LIDAR_REWARD_WEIGHT = 0.5

# --- scene sampling (reset without a fixed scene) ---
GOAL_DISTANCE_RANGE = (1.0, 1.6)  # m, start-to-goal distance
START_HEADING_ERROR = np.pi / 2  # initial heading error to the goal is uniform in ± this
OBSTACLE_RADIUS = 0.15  # m
P_OBSTACLE_IN_WAY = 0.7  # fraction of episodes whose obstacle sits on the start-goal segment
IN_WAY_ALONG = (0.35, 0.65)  # fraction of the start-goal segment
IN_WAY_LATERAL = 0.2  # m, |lateral offset| from the segment at most this (so a straight path collides)
ASIDE_ALONG = (0.2, 0.8)
ASIDE_LATERAL = (0.45, 0.8)  # m, |lateral offset| of an obstacle that is not in the way

ENV_ID = "fedora/TurtleBotNav-v0"


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap to (−π, π] (π stays π, −π becomes π)."""
    if isinstance(angle, float | int):
        wrapped = math.remainder(angle, 2.0 * math.pi)
        return math.pi if wrapped <= -math.pi else wrapped
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


# ----------------------------------------------------------------------------------------------- LIDAR


def bresenham(x0: int, y0: int, x1: int, y1: int) -> list[tuple[int, int]]:
    """Grid cells on the line from (x0, y0) to (x1, y1), both endpoints included, in order from the start.

    The integer Bresenham algorithm for all octants: ``max(|dx|, |dy|) + 1`` cells, one per step along
    the major axis.
    """
    dx, dy = abs(x1 - x0), -abs(y1 - y0)
    sx = 1 if x1 >= x0 else -1
    sy = 1 if y1 >= y0 else -1
    error = dx + dy
    x, y = x0, y0
    cells = [(x, y)]
    while (x, y) != (x1, y1):
        doubled = 2 * error
        if doubled >= dy:
            error += dy
            x += sx
        if doubled <= dx:
            error += dx
            y += sy
        cells.append((x, y))
    return cells


@lru_cache(maxsize=4)
def _line_table(range_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Bresenham lines from (0, 0) to every endpoint in the square [−R, R]^2, padded to R + 1 cells.

    Returns ``offsets [(2R+1)^2, R+1, 2]`` (padding repeats the endpoint) and ``lengths [(2R+1)^2]``
    (number of cells, robot cell included); endpoint ``(ex, ey)`` has key ``(ex + R)(2R + 1) + ey + R``.
    """
    side = 2 * range_cells + 1
    offsets = np.zeros((side * side, range_cells + 1, 2), dtype=np.int16)
    lengths = np.zeros(side * side, dtype=np.int64)
    for ex in range(-range_cells, range_cells + 1):
        for ey in range(-range_cells, range_cells + 1):
            key = (ex + range_cells) * side + ey + range_cells
            line = np.asarray(bresenham(0, 0, ex, ey), dtype=np.int16)
            offsets[key, : len(line)] = line
            offsets[key, len(line) :] = line[-1]
            lengths[key] = len(line)
    offsets.setflags(write=False)
    lengths.setflags(write=False)
    return offsets, lengths


def beam_endpoints(angles: np.ndarray, range_cells: int) -> np.ndarray:
    """Integer cell offsets ``[B, 2]`` of each beam's end at ``range_cells``: nearest cell (numpy rint)."""
    angles = np.asarray(angles, dtype=np.float64)
    ends = np.empty((angles.size, 2), dtype=np.int64)
    ends[:, 0] = np.rint(range_cells * np.cos(angles))
    ends[:, 1] = np.rint(range_cells * np.sin(angles))
    return ends


def lidar_scan(grid: np.ndarray, origin: tuple[int, int], angles: np.ndarray, range_cells: int) -> np.ndarray:
    """Simulated LIDAR counts ``[B]`` on a boolean occupancy grid (``grid[i, j]`` True = occupied).

    Each beam is the Bresenham line from the robot's cell ``origin`` to the cell nearest to
    ``origin + range_cells · (cos a, sin a)``. The reading is the number of free cells after the
    robot's own cell and before the first occupied one; ``max(|ex|, |ey|)`` when the whole beam is free
    and 0 when the robot's own cell is occupied. Cells outside the grid count as free.
    """
    return _scan(grid, origin, beam_endpoints(angles, range_cells), range_cells)[0]


def _beam_keys(ends: np.ndarray, range_cells: int) -> np.ndarray:
    return (ends[:, 0] + range_cells) * (2 * range_cells + 1) + ends[:, 1] + range_cells


def _beam_cells(origin: tuple[int, int], ends: np.ndarray, range_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Cells ``[B, R+1, 2]`` of the beams ending at offsets ``ends [B, 2]`` (padded) and their max counts."""
    offsets, lengths = _line_table(range_cells)
    keys = _beam_keys(ends, range_cells)
    return offsets[keys] + np.asarray(origin, dtype=np.int64), lengths[keys] - 1


def _counts(occupied: np.ndarray, max_counts: np.ndarray) -> np.ndarray:
    """Free cells before the first occupied one (cell 0 is the robot's); ``occupied [B, R+1]``."""
    occupied = occupied & (np.arange(occupied.shape[1]) <= max_counts[:, None])  # padding is not on the line
    first_hit = occupied.argmax(axis=1)
    return np.where(occupied[np.arange(len(first_hit)), first_hit], np.maximum(first_hit - 1, 0), max_counts)


def _scan(
    grid: np.ndarray, origin: tuple[int, int], ends: np.ndarray, range_cells: int
) -> tuple[np.ndarray, np.ndarray]:
    """(counts, max counts) of the beams ending at cell offsets ``ends [B, 2]`` on ``grid``."""
    cells, max_counts = _beam_cells(origin, ends, range_cells)
    cx, cy = cells[..., 0], cells[..., 1]
    inside = (cx >= 0) & (cx < grid.shape[0]) & (cy >= 0) & (cy < grid.shape[1])
    occupied = grid[np.clip(cx, 0, grid.shape[0] - 1), np.clip(cy, 0, grid.shape[1] - 1)] & inside
    return _counts(occupied, max_counts), max_counts


def disc_lidar_scan(
    pose: tuple[float, float, float],
    disc: tuple[float, float, float] | None,
    angles: np.ndarray = BEAM_ANGLES,
    range_cells: int = LIDAR_RANGE_CELLS,
) -> tuple[np.ndarray, np.ndarray]:
    """(counts, max counts) at ``pose`` with one disc obstacle ``(x, y, radius)`` (robot-frame ``angles``).

    Same readings as :func:`lidar_scan` on :func:`disc_occupancy`'s grid around the robot's cell, but
    the occupancy test runs only on the beams' cells.
    """
    offsets, lengths = _line_table(range_cells)
    keys = _beam_keys(beam_endpoints(np.asarray(angles) + pose[2], range_cells), range_cells)
    max_counts = lengths[keys] - 1
    if disc is None or math.hypot(disc[0] - pose[0], disc[1] - pose[1]) > (range_cells + 2) * CELL_SIZE + disc[2]:
        return max_counts, max_counts  # nothing within range
    cell = np.array([math.floor(pose[0] / CELL_SIZE), math.floor(pose[1] / CELL_SIZE)])
    centres = (offsets[keys] + (cell + 0.5)) * CELL_SIZE
    occupied = (centres[..., 0] - disc[0]) ** 2 + (centres[..., 1] - disc[1]) ** 2 <= disc[2] * disc[2]
    return _counts(occupied, max_counts), max_counts


def disc_occupancy(center_cell: tuple[int, int], half_size: int, disc: tuple[float, float, float] | None) -> np.ndarray:
    """Local occupancy grid ``[2h+1, 2h+1]`` around ``center_cell`` (its index ``(h, h)``): a cell is
    occupied when its centre lies inside the disc ``(x, y, radius)``."""
    side = 2 * half_size + 1
    if disc is None:
        return np.zeros((side, side), dtype=bool)
    ox, oy, radius = disc
    span = (np.arange(side) - half_size + 0.5) * CELL_SIZE
    xs = center_cell[0] * CELL_SIZE + span - ox
    ys = center_cell[1] * CELL_SIZE + span - oy
    return xs[:, None] ** 2 + ys[None, :] ** 2 <= radius * radius


# ---------------------------------------------------------------------------------------------- reward


def goal_errors(pose: tuple[float, float, float], goal: tuple[float, float]) -> dict[str, float]:
    """The appendix's d^g, θ^g, c.t.e., a.t.e. and h.e. (θ^g by atan2; h.e. wrapped to (−π, π])."""
    x, y, theta = pose
    gx, gy = goal
    distance = math.hypot(gx - x, gy - y)
    goal_heading = math.atan2(gy - y, gx - x)
    heading_error = float(wrap_angle(goal_heading - theta))
    return {
        "distance": distance,
        "goal_heading": goal_heading,
        "cross_track": distance * math.sin(goal_heading - theta),
        "along_track": abs(gx - x) + abs(gy - y),
        "heading": heading_error,
    }


def reached_goal(
    pose: tuple[float, float, float], goal: tuple[float, float], threshold: float = GOAL_THRESHOLD
) -> bool:
    return abs(pose[0] - goal[0]) <= threshold and abs(pose[1] - goal[1]) <= threshold


def navigation_reward(
    pose: tuple[float, float, float],
    goal: tuple[float, float],
    lidar_fraction: np.ndarray,
    *,
    collided: bool,
    out_of_bounds: bool,
    goal_threshold: float = GOAL_THRESHOLD,
    lidar_weight: float = LIDAR_REWARD_WEIGHT,
) -> float:
    """The appendix's R_t, branches checked in the paper's order: goal, boundary, collision, shaping.

    ``lidar_fraction`` is the per-beam reading / max count (the observation's LIDAR part).
    """
    if reached_goal(pose, goal, goal_threshold):
        return REWARD_GOAL
    if out_of_bounds:
        return REWARD_OUT_OF_BOUNDS
    if collided:
        return REWARD_COLLISION
    errors = goal_errors(pose, goal)
    # |h.e.|: the paper's signed h.e. would pay the robot for keeping the goal on its right.
    tracking = errors["cross_track"] ** 2 + errors["along_track"] + abs(errors["heading"])
    return -tracking + lidar_weight * float(np.sum(lidar_fraction)) / len(lidar_fraction)


# ----------------------------------------------------------------------------------------------- scene


@dataclass(frozen=True)
class Scene:
    """One episode's layout: start pose, goal, obstacle disc (``obstacle=None``: no obstacle)."""

    start: tuple[float, float, float]  # (x, y, θ)
    goal: tuple[float, float]
    obstacle: tuple[float, float] | None
    obstacle_radius: float = OBSTACLE_RADIUS

    @property
    def boundary(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max): BOUNDARY_MARGIN beyond the start and the goal."""
        xs, ys = (self.start[0], self.goal[0]), (self.start[1], self.goal[1])
        margin = BOUNDARY_MARGIN
        return (min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin)

    @staticmethod
    def on_segment(
        start: tuple[float, float, float],
        goal: tuple[float, float],
        along: float,
        lateral: float,
        obstacle_radius: float = OBSTACLE_RADIUS,
    ) -> Scene:
        """Obstacle at fraction ``along`` of the start-goal segment, ``lateral`` m to its left (CCW)."""
        sx, sy = start[0], start[1]
        ux, uy = goal[0] - sx, goal[1] - sy
        length = math.hypot(ux, uy)
        nx, ny = -uy / length, ux / length
        obstacle = (float(sx + along * ux + lateral * nx), float(sy + along * uy + lateral * ny))
        return Scene(
            start=(float(start[0]), float(start[1]), float(start[2])),
            goal=(float(goal[0]), float(goal[1])),
            obstacle=obstacle,
            obstacle_radius=obstacle_radius,
        )


def sample_scene(rng: np.random.Generator, p_obstacle_in_way: float = P_OBSTACLE_IN_WAY) -> Scene:
    """Start at the origin, goal 1.0-1.6 m away in any direction, initial heading error within ±90°;
    the obstacle is on the start-goal segment with probability ``p_obstacle_in_way``, else off to a side."""
    distance = rng.uniform(*GOAL_DISTANCE_RANGE)
    bearing = rng.uniform(-np.pi, np.pi)
    goal = (distance * math.cos(bearing), distance * math.sin(bearing))
    heading = float(wrap_angle(bearing + rng.uniform(-START_HEADING_ERROR, START_HEADING_ERROR)))
    if rng.uniform() < p_obstacle_in_way:
        along, lateral = rng.uniform(*IN_WAY_ALONG), rng.uniform(-IN_WAY_LATERAL, IN_WAY_LATERAL)
    else:
        along, lateral = rng.uniform(*ASIDE_ALONG), rng.choice([-1.0, 1.0]) * rng.uniform(*ASIDE_LATERAL)
    return Scene.on_segment((0.0, 0.0, heading), goal, along, lateral)


def _as_scene(value: Any) -> Scene:
    if isinstance(value, Scene):
        return value
    if isinstance(value, dict):
        return Scene(**value)
    raise TypeError(f"scene: expected a Scene or a dict of its fields, got {type(value).__name__}")


# ------------------------------------------------------------------------------------------------- env


class TurtleBotNavEnv(gymnasium.Env):
    """Waypoint navigation past one disc obstacle. See the module docstring for spaces and units.

    ``scene`` fixes the layout of every episode; ``reset(options={"scene": ...})`` fixes one episode's.
    Otherwise each reset samples a layout from the env's seeded ``np_random``.
    Episodes end at the goal, a collision or leaving the boundary (terminated) or after ``max_steps``
    (truncated). ``info`` carries ``is_success``, ``is_collision``, ``out_of_bounds``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scene: Scene | dict | None = None,
        max_steps: int = MAX_EPISODE_STEPS,
        p_obstacle_in_way: float = P_OBSTACLE_IN_WAY,
        lidar_reward_weight: float = LIDAR_REWARD_WEIGHT,
    ):
        self.fixed_scene = None if scene is None else _as_scene(scene)
        self.max_steps = int(max_steps)
        self.p_obstacle_in_way = float(p_obstacle_in_way)
        self.lidar_reward_weight = float(lidar_reward_weight)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        low = np.concatenate([[0.0, -1.0, -1.0], np.zeros(N_BEAMS)]).astype(np.float32)
        high = np.concatenate([[4.0, 1.0, 1.0], np.ones(N_BEAMS)]).astype(np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.scene: Scene | None = None
        self.pose = np.zeros(3)
        self.steps = 0

    @staticmethod
    def scale_action(action: np.ndarray) -> tuple[float, float]:
        """[-1, 1]^2 -> (v, ω) in physical units (clipped first)."""
        a0, a1 = (min(max(float(a), -1.0), 1.0) for a in np.asarray(action).reshape(2))
        return (a0 + 1.0) * 0.5 * V_MAX, a1 * OMEGA_MAX

    @staticmethod
    def kinematics(pose: np.ndarray, v: float, omega: float, dt: float = DT) -> np.ndarray:
        """One differential-drive step (appendix eq.): position moves along the current θ, then θ turns."""
        x, y, theta = pose
        return np.array(
            [x + dt * v * math.cos(theta), y + dt * v * math.sin(theta), wrap_angle(float(theta + dt * omega))]
        )

    def _scene(self) -> Scene:
        if self.scene is None:
            raise RuntimeError("TurtleBotNavEnv used before reset")
        return self.scene

    def _pose(self) -> tuple[float, float, float]:
        x, y, theta = self.pose
        return float(x), float(y), float(theta)

    def lidar_fraction(self) -> np.ndarray:
        """Per-beam reading / max count at the current pose."""
        scene = self._scene()
        disc = None if scene.obstacle is None else (*scene.obstacle, scene.obstacle_radius)
        counts, max_counts = disc_lidar_scan(self._pose(), disc)
        return counts / max_counts

    def _observe(self, lidar: np.ndarray) -> np.ndarray:
        errors = goal_errors(self._pose(), self._scene().goal)
        head = [min(errors["distance"] / DISTANCE_SCALE, 4.0), math.sin(errors["heading"]), math.cos(errors["heading"])]
        return np.concatenate([head, lidar]).astype(np.float32)

    def _collided(self) -> bool:
        scene = self._scene()
        if scene.obstacle is None:
            return False
        ox, oy = scene.obstacle
        return math.hypot(self.pose[0] - ox, self.pose[1] - oy) < scene.obstacle_radius + ROBOT_RADIUS

    def _out_of_bounds(self) -> bool:
        x_min, x_max, y_min, y_max = self._scene().boundary
        return not (x_min <= self.pose[0] <= x_max and y_min <= self.pose[1] <= y_max)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and options.get("scene") is not None:
            self.scene = _as_scene(options["scene"])
        elif self.fixed_scene is not None:
            self.scene = self.fixed_scene
        else:
            self.scene = sample_scene(self.np_random, self.p_obstacle_in_way)
        self.pose = np.asarray(self.scene.start, dtype=np.float64).copy()
        self.steps = 0
        lidar = self.lidar_fraction()
        return self._observe(lidar), {"is_success": False, "is_collision": False, "out_of_bounds": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.scene is None:
            raise RuntimeError("TurtleBotNavEnv.step called before reset")
        v, omega = self.scale_action(action)
        self.pose = self.kinematics(self.pose, v, omega)
        self.steps += 1
        lidar = self.lidar_fraction()
        success = reached_goal(self._pose(), self.scene.goal)
        out = self._out_of_bounds()
        collided = self._collided()
        reward = navigation_reward(
            self._pose(),
            self.scene.goal,
            lidar,
            collided=collided,
            out_of_bounds=out,
            lidar_weight=self.lidar_reward_weight,
        )
        terminated = success or out or collided
        truncated = (not terminated) and self.steps >= self.max_steps
        # Flags follow the reward's branch order, so exactly one is set when an episode terminates.
        info = {
            "is_success": success,
            "out_of_bounds": out and not success,
            "is_collision": collided and not (success or out),
        }
        return self._observe(lidar), float(reward), terminated, truncated, info


if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID, entry_point="common.tasks.turtlebot.env:TurtleBotNavEnv", max_episode_steps=MAX_EPISODE_STEPS
    )
