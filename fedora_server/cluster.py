"""A grid's runs as tasks on a Ray cluster: ``fedora experiment FILE --ray ADDRESS``.

Each group that :func:`~common.runs.experiment.run_groups` makes (one run, or up to ``--together`` batched-engine
runs trained as one computation) is one Ray task asking for the CPUs and GPUs its group trains with. The runs
are the batched engine's and the offline baselines', which train inside the task's process; a Flower
simulation attaches to a cluster by itself instead (docs/experiments.md, "A grid on a Ray cluster"). Every node
must run the same fedora-flower install and see the output directory at the same path (a shared file system);
the data directory too, or each node builds its own copy of a partition (the draw is the seed's, wherever it is
built). A task lost with its node, or with its worker process, is retried by Ray on a node that is still there,
up to ``RETRIES`` times, and each of its runs resumes from its own last checkpoint, as a grid run again does.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable

import ray
from ray.exceptions import RayError, RayTaskError

from common.runs.config import ConfigError, ExperimentConfig, data_dir
from common.runs.experiment import PlannedRun, run_groups, run_state
from fedora_server.cli.experiment import execute, execute_together

RETRIES = 3  # a group's task is started again at most this often after its node or worker died


def group_resources(config: ExperimentConfig) -> dict[str, float]:
    """What a group's task asks the cluster for: the threads it trains with, and a GPU for ``device: cuda``
    (``auto`` asks for none, so it takes a GPU only where the node has one that no task claimed)."""
    return {"num_cpus": float(config.torch_threads), "num_gpus": 1.0 if config.device == "cuda" else 0.0}


def run_group(group: list[PlannedRun], labels: list[str]) -> list[str]:
    """The task: the group's runs, started or resumed in their directories; returns each run's state."""
    if len(group) == 1:
        execute(group[0].config, group[0].run_dir, labels[0])
    else:
        execute_together(group, labels)
    return [run_state(run) for run in group]


def run_experiment_on_ray(
    address: str,
    runs: list[PlannedRun],
    together: int,
    on_result: Callable[[], None],
    progress: Callable[[str], None] = print,
) -> dict[str, int]:
    """Every run that is not done yet, as Ray tasks at ``address``, all submitted at once; ``on_result``
    rewrites the report as each task ends. Returns the count of runs by outcome, as ``run_experiment``."""
    states = [run_state(run) for run in runs]  # every stale directory is refused before anything runs
    todo = [absolute_data_dir(run) for run, state in zip(runs, states) if state in ("new", "partial")]
    for run in todo:
        if run.config.federated and run.config.engine != "batched":
            raise ConfigError(
                f"--ray: {run.cell}, seed {run.seed} has engine {run.config.engine}; a grid on Ray trains on the "
                "batched engine (--set engine=batched), or a Flower simulation joins the cluster by itself "
                "(docs/experiments.md)"
            )
    counts = {"skipped": len(runs) - len(todo), "finished": 0, "failed": 0}
    progress(f"{len(runs)} runs: {counts['skipped']} already done, {len(todo)} to run on the Ray cluster at {address}")
    if not todo:
        return counts
    try:
        ray.init(address=address, logging_level=logging.WARNING, configure_logging=False)
    except (ConnectionError, ValueError) as error:
        raise ConfigError(f"--ray {address}: no Ray cluster to connect to ({error})") from None
    try:
        task = ray.remote(max_retries=RETRIES)(run_group)
        pending = {}
        for number, group in enumerate(run_groups(todo, together), 1):
            labels = [f"[{number}.{i}] {run.cell}, seed {run.seed}" for i, run in enumerate(group, 1)]
            for label, run in zip(labels, group):
                progress(f"{label}: {run.run_dir}")
            ref = task.options(**group_resources(group[0].config)).remote(group, labels)
            pending[ref] = (group, labels)
        while pending:
            [ref], _ = ray.wait(list(pending), num_returns=1)
            group, labels = pending.pop(ref)
            try:
                ray.get(ref)
            except RayTaskError as error:  # the run itself raised: retrying would raise again
                progress(f"{labels[0]}: {error.cause}")
            except RayError as error:  # its node or worker died more often than RETRIES
                progress(f"{labels[0]}: lost on the cluster ({type(error).__name__}) after {RETRIES} retries")
            on_result()
            for label, run in zip(labels, group):
                outcome = run_state(run)
                counts["finished" if outcome == "finished" else "failed"] += 1
                progress(f"{label}: {outcome}")
    finally:
        ray.shutdown()
    return counts


def absolute_data_dir(run: PlannedRun) -> PlannedRun:
    """The run with its data directory resolved here, since a task's working directory and environment are
    its node's."""
    config = dataclasses.replace(run.config, data_dir=str(data_dir(run.config).resolve()))
    return dataclasses.replace(run, config=config)
