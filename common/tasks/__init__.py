"""The tasks layer: one :class:`~common.tasks.base.Task` interface and the tasks behind it.

Imports the algorithm and data layers; nothing here knows about runs, configs or Flower.
Add a task by subclassing :class:`~common.tasks.base.Task` and listing it in :data:`TASKS`.
"""

from __future__ import annotations

from common.tasks.base import Task, TaskError
from common.tasks.citylearn import CITYLEARN
from common.tasks.mujoco import HALFCHEETAH, HOPPER, WALKER2D
from common.tasks.pendulum import PENDULUM
from common.tasks.turtlebot import TURTLEBOT

TASKS: dict[str, Task] = {task.name: task for task in (TURTLEBOT, PENDULUM, HOPPER, HALFCHEETAH, WALKER2D, CITYLEARN)}


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise TaskError(f"config field 'task' = {name!r}; expected one of {', '.join(TASKS)}")
    return TASKS[name]
