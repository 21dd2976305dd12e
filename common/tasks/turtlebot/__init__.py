"""The paper's mobile-robot task: waypoint navigation with obstacle avoidance on a simulated TurtleBot3.

:mod:`.env` is the simulator (registered with gymnasium as ``fedora/TurtleBotNavEnv-v0``),
:mod:`.behaviours` the four scripted behaviour policies, :mod:`.plot` the trajectory figure.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.tasks.base import BehaviourPolicy, Policy, Task
from common.tasks.turtlebot.behaviours import BEHAVIOUR_LEVELS, make_behaviour
from common.tasks.turtlebot.env import ENV_ID
from common.tasks.turtlebot.plot import plot_run_trajectories


@dataclass(frozen=True)
class TurtleBotTask(Task):
    def make_behaviour(self, level: str, rng: np.random.Generator) -> BehaviourPolicy:
        return make_behaviour(level, rng)

    def plot_policies(self, path: Path, policies: Mapping[str, Policy]) -> bool:
        plot_run_trajectories(path, policies)
        return True


TURTLEBOT = TurtleBotTask(
    "turtlebot", ENV_ID, BEHAVIOUR_LEVELS, expert_level="expert", random_level="collides", reports_success=True
)
