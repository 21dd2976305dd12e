"""``fedora trajectories``: several finished runs' final policies in their task's own figure."""

from __future__ import annotations

from pathlib import Path

import yaml

from common.runs.config import ConfigError
from common.runs.recorder import numpy_policy
from common.tasks import get_task
from common.tasks.base import Policy


def plot_compared_runs(run_dirs: list[Path], path: Path) -> list[str]:
    """The behaviours and the final policy (``policy.npz``) of each finished run, FEDORA and baselines alike;
    returns the labels drawn. A run that is not finished, or of another task, is an error naming its directory
    and the missing or wrong field."""
    learned: dict[str, Policy] = {}
    tasks = set()
    for run_dir in map(Path, run_dirs):
        config_file, policy_file = run_dir / "config.yaml", run_dir / "policy.npz"
        if not config_file.is_file() or not policy_file.is_file():
            raise ConfigError(f"{run_dir}: not a finished run (needs config.yaml and policy.npz)")
        config = yaml.safe_load(config_file.read_text()) or {}
        tasks.add(config.get("task"))
        if len(tasks) > 1:
            raise ConfigError(
                f"{config_file}: field 'task' = {config.get('task')!r}; the other runs are of "
                f"{', '.join(sorted(map(str, tasks - {config.get('task')})))}"
            )
        label = f"learned: {config.get('algorithm')} (seed {config.get('seed')})"
        learned[label if label not in learned else f"{label} {run_dir.name}"] = numpy_policy(policy_file)
    (task_name,) = tasks
    if not get_task(str(task_name)).plot_policies(path, learned):
        raise ConfigError(f"{run_dirs[0] / 'config.yaml'}: field 'task' = {task_name!r} has no trajectory figure")
    return list(learned)
