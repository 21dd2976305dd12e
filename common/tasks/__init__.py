"""The tasks layer: one :class:`~common.tasks.base.Task` interface and the tasks behind it.

Imports the algorithm and data layers; nothing here knows about runs, configs or Flower.
Add a task by subclassing :class:`~common.tasks.base.Task` and listing it in :data:`TASKS`, or, from a
package of your own, through the entry-point group ``fedora.tasks`` (:mod:`common.tasks.plugins`).
"""

from __future__ import annotations

from common.tasks.base import Task, TaskError
from common.tasks.citylearn import CITYLEARN
from common.tasks.mujoco import HALFCHEETAH, HOPPER, WALKER2D
from common.tasks.pendulum import PENDULUM
from common.tasks.plugins import installed_entry_points, load_plugin
from common.tasks.turtlebot import TURTLEBOT

TASKS: dict[str, Task] = {task.name: task for task in (TURTLEBOT, PENDULUM, HOPPER, HALFCHEETAH, WALKER2D, CITYLEARN)}


def get_task(name: str) -> Task:
    """A built-in task, else one an installed package registers under ``fedora.tasks``."""
    if name in TASKS:
        return TASKS[name]
    installed = installed_entry_points()
    if name in installed:
        return load_plugin(installed[name])
    raise TaskError(f"config field 'task' = {name!r}; expected one of {', '.join(available_tasks())}")


def available_tasks() -> list[str]:
    """Every task a config may name: the built-in ones, offline (your own data) and the installed plugins."""
    return [*TASKS, "offline", *sorted(set(installed_entry_points()) - set(TASKS))]
