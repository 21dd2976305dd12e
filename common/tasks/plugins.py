"""Tasks of other packages: a package registers a full :class:`~common.tasks.base.Task` (environment, behaviour
policies, references) under the entry-point group ``fedora.tasks``, without editing this one::

    [project.entry-points."fedora.tasks"]
    my-robot = "my_package.tasks:MY_ROBOT"   # a Task instance, or a callable returning one

The entry point's name is the name configs give as ``task``.
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from common.tasks.base import Task, TaskError

GROUP = "fedora.tasks"


def installed_entry_points() -> dict[str, EntryPoint]:
    return {point.name: point for point in entry_points(group=GROUP)}


def load_plugin(point: EntryPoint) -> Task:
    """The task an entry point names; one line naming the entry point when it is not one."""
    try:
        loaded = point.load()
    except Exception as error:  # any import error of the other package
        raise TaskError(
            f"task plugin {point.name!r} ({point.value}): cannot be loaded ({type(error).__name__}: {error})"
        ) from None
    task = loaded() if callable(loaded) and not isinstance(loaded, Task) else loaded
    if not isinstance(task, Task):
        raise TaskError(
            f"task plugin {point.name!r} ({point.value}) is a {type(task).__name__}, not a common.tasks.base.Task"
        )
    if task.name != point.name:
        raise TaskError(f"task plugin {point.name!r} ({point.value}) names its task {task.name!r}; the two must agree")
    return task
