"""Trajectory plot of several policies from one fixed TurtleBot scene (start, goal, obstacle)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from common.figures import pyplot
from common.files import write_with
from common.tasks.base import ALGORITHM_COLOURS, LEVEL_COLOURS, Policy
from common.tasks.turtlebot.behaviours import BEHAVIOUR_LEVELS, make_behaviour
from common.tasks.turtlebot.env import (
    GOAL_THRESHOLD,
    ROBOT_RADIUS,
    Scene,
    TurtleBotNavEnv,
)


def _scene(scene: Scene | Mapping) -> Scene:
    """A Scene, a dict of Scene fields, or env kwargs holding ``scene``."""
    if isinstance(scene, Scene):
        return scene
    if "scene" in scene:
        return _scene(scene["scene"])
    return Scene(**scene)


def rollout(scene: Scene | Mapping, policy: Policy) -> tuple[np.ndarray, dict]:
    """Positions ``[T, 2]`` (start included) of one episode in ``scene`` and its final info."""
    env = TurtleBotNavEnv(scene=_scene(scene))
    observation, info = env.reset(seed=0)
    if hasattr(policy, "reset"):
        policy.reset()
    path, done = [env.pose[:2].copy()], False
    while not done:
        observation, _, terminated, truncated, info = env.step(policy(observation))
        path.append(env.pose[:2].copy())
        done = terminated or truncated
    return np.asarray(path), info


def rollout_path(scene: Scene | Mapping, policy: Policy) -> np.ndarray:
    """Positions ``[T, 2]`` of one episode of ``policy`` in ``scene``, start included."""
    return rollout(scene, policy)[0]


def plot_trajectories(
    scene: Scene | Mapping, policies: Mapping[str, Policy], path: str | Path, title: str | None = None
) -> None:
    """Draw each policy's path from the scene's start; write ``path`` (PNG) atomically."""
    scene = _scene(scene)
    plt = pyplot()
    figure, axes = plt.subplots(figsize=(6, 6))
    x_min, x_max, y_min, y_max = scene.boundary
    axes.add_patch(
        plt.Rectangle((x_min, y_min), x_max - x_min, y_max - y_min, fill=False, ls="--", color="grey", label="boundary")
    )
    if scene.obstacle is not None:
        axes.add_patch(plt.Circle(scene.obstacle, scene.obstacle_radius, color="black", label="obstacle"))
        axes.add_patch(
            plt.Circle(
                scene.obstacle,
                scene.obstacle_radius + ROBOT_RADIUS,
                fill=False,
                ls=":",
                color="black",
                label="collision radius",
            )
        )
    axes.add_patch(
        plt.Rectangle(
            (scene.goal[0] - GOAL_THRESHOLD, scene.goal[1] - GOAL_THRESHOLD),
            2 * GOAL_THRESHOLD,
            2 * GOAL_THRESHOLD,
            color="tab:green",
            alpha=0.4,
        )
    )
    axes.plot(*scene.goal, marker="*", ms=14, color="tab:green", ls="none", label="goal")
    sx, sy, st = scene.start
    axes.annotate(
        "",
        xy=(sx + 0.2 * np.cos(st), sy + 0.2 * np.sin(st)),
        xytext=(sx, sy),
        arrowprops={"arrowstyle": "->", "color": "tab:blue"},
    )
    axes.plot(sx, sy, marker="o", color="tab:blue", ls="none", label="start")
    for name, policy in policies.items():
        positions, info = rollout(scene, policy)
        outcome = (
            "goal"
            if info["is_success"]
            else "collision"
            if info["is_collision"]
            else "out of bounds"
            if info["out_of_bounds"]
            else "time-out"
        )
        (line,) = axes.plot(positions[:, 0], positions[:, 1], lw=1.8, label=f"{name} ({outcome})", **line_style(name))
        axes.plot(*positions[-1], marker="x" if outcome != "goal" else "o", ms=8, color=line.get_color())
    axes.set_xlim(x_min - 0.1, x_max + 0.1)
    axes.set_ylim(y_min - 0.1, y_max + 0.1)
    axes.set_aspect("equal")
    axes.set_xlabel("x [m]")
    axes.set_ylabel("y [m]")
    axes.set_title(title or "TurtleBot trajectories")
    axes.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)  # outside: keep the paths visible
    try:
        write_with(path, lambda stream: figure.savefig(stream, format="png", dpi=120, bbox_inches="tight"))
    finally:
        plt.close(figure)


def line_style(label: str) -> dict[str, Any]:
    """Behaviours dashed in their level's colour; learned policies solid in their algorithm's."""
    if label.startswith("behaviour: "):
        return {"color": LEVEL_COLOURS.get(label.removeprefix("behaviour: "), "grey"), "ls": "--"}
    algorithm = label.removeprefix("learned: ").split(" ")[0]
    return {"color": ALGORITHM_COLOURS.get(algorithm, "tab:blue"), "ls": "-"}


# The scene of the run-end figure, as in the paper's: the obstacle sits on the way to the goal.
DEMO_SCENE = Scene.on_segment(start=(0.0, 0.0, 0.0), goal=(1.4, 0.0), along=0.5, lateral=0.05)


def plot_run_trajectories(path: str | Path, learned: Mapping[str, Policy], seed: int = 0) -> None:
    """The four behaviour policies and the learned policies from :data:`DEMO_SCENE`, in one PNG."""
    rng = np.random.default_rng(seed)
    policies: dict[str, Policy] = {}
    for level in BEHAVIOUR_LEVELS:
        behaviour = make_behaviour(level, rng)
        behaviour.reset()
        policies[f"behaviour: {level}"] = behaviour
    policies.update(learned)
    plot_trajectories(DEMO_SCENE, policies, path, title="paths from one start, goal and obstacle")
