"""``fedora experiment``: a grid of runs over config fields and seeds, resumable, with one report at the end.

An experiment file (YAML)::

    name: fig5-turtlebot              # the output directory's default name
    base: turtlebot                   # a config file or packaged config; omitted = the defaults
    set: {rounds: 100}                # fields every cell shares
    grid: {algorithm: [fedora, fed-a], seed: [0, 1, 2, 3]}
    cells:                            # optional named variants, crossed with the grid
      - {name: no-decay, set: {local_decay: false}}
    note: "measured here: ..."        # free text, copied into the report

Each cell is one point of the grid (times one variant of ``cells``); each cell runs once per seed.
A field is set, lowest precedence first, by the base config, ``set``, the variant, the grid, then
``--set`` on the command line. Runs go to ``<out>/runs/<cell>__seed<k>``: a run that finished is
skipped, an interrupted one resumes (federations from their checkpoint, offline baselines from the
start), and one whose recorded config differs from the file's is refused, naming the fields. A grid value
given twice, and two cells whose names make one directory name, are refused before anything runs; a grid
of more than ``CONFIRM_RUNS`` runs runs only with ``--yes``.
Experiments run on the batched engine unless the file sets ``engine``.
"""

from __future__ import annotations

import itertools
import json
import math
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from common.runs.config import (
    PACKAGED_CONFIGS,
    ConfigError,
    ExperimentConfig,
    check_known_fields,
    coerce_field,
    load_config,
    packaged_or_path,
    parse_overrides,
)
from common.runs.engine import together_key
from common.runs.rundir import read_summary, recorded_differences

EXPERIMENT_KEYS = ("name", "base", "set", "grid", "cells", "note")
# Above this many runs an experiment runs only when asked twice (--yes): a typo in a grid can plan years.
CONFIRM_RUNS = 1000
SLUG_PATTERN = re.compile(r"[^A-Za-z0-9_.=-]+")


@dataclass(frozen=True)
class Experiment:
    name: str
    base: str | None
    settings: dict[str, Any]
    grid: dict[str, list[Any]]
    variants: list[tuple[str, dict[str, Any]]]  # (name, settings); one unnamed variant when the file has none
    note: str
    source: Path


@dataclass(frozen=True)
class PlannedRun:
    cell: str
    seed: int
    config: ExperimentConfig
    run_dir: Path


PACKAGED_EXPERIMENTS = PACKAGED_CONFIGS / "experiments"


def experiment_path(name: str | Path) -> Path:
    """A file that exists, else a packaged experiment by name (``fig5-turtlebot``)."""
    return packaged_or_path(name, PACKAGED_EXPERIMENTS, "experiment")


def packaged_experiment(run_names: Iterable[str]) -> Experiment | None:
    """The packaged experiment the runs were planned from (a grid's run is named EXPERIMENT/CELL), for a report
    made later by ``fedora report``; None when they name none, or more than one."""
    experiments = {str(name).split("/", 1)[0] for name in run_names if "/" in str(name)}
    if len(experiments) != 1:
        return None
    [name] = experiments
    if not (PACKAGED_EXPERIMENTS / f"{name}.yaml").is_file():
        return None
    return load_experiment(name)


def load_experiment(source: str | Path) -> Experiment:
    """Read and check an experiment file; every error names the file and the key."""
    path = experiment_path(source)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML ({error})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping with keys {', '.join(EXPERIMENT_KEYS)}")
    unknown = sorted(set(raw) - set(EXPERIMENT_KEYS))
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(EXPERIMENT_KEYS)}")
    name = raw.get("name")
    if not isinstance(name, str) or SLUG_PATTERN.search(name) or not name:
        raise ConfigError(f"{path}: key 'name' = {name!r}; expected a name of letters, digits, '.', '_', '-'")
    settings = _mapping(raw.get("set", {}), path, "set")
    grid = _mapping(raw.get("grid", {}), path, "grid")
    for field, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{path}: grid field '{field}' = {values!r}; expected a non-empty list of values")
    check_known_fields([*settings, *grid], str(path))
    if "seed" in grid:
        grid["seed"] = [coerce_field("seed", seed, f"{path}: grid") for seed in grid["seed"]]
    for field, values in grid.items():
        _refuse_repeats(values, f"{path}: grid field '{field}'")
    variants = [_variant(item, path, index) for index, item in enumerate(raw.get("cells") or [])]
    names = [variant for variant, _ in variants]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: key 'cells' has repeated names {sorted({n for n in names if names.count(n) > 1})}")
    base = raw.get("base")
    return Experiment(
        name,
        None if base is None else str(base),
        settings,
        grid,
        variants or [("", {})],
        str(raw.get("note", "")).strip(),
        path,
    )


def _refuse_repeats(values: Sequence[Any], what: str) -> None:
    """Two equal values would be two runs of one config, in one run directory."""
    seen: set[str] = set()
    repeated = []
    for value in values:
        key = json.dumps(value, sort_keys=True, default=str)
        if key in seen:
            repeated.append(value)
        seen.add(key)
    if repeated:
        raise ConfigError(f"{what} repeats value(s) {', '.join(map(repr, repeated))}; give each value once")


def planned_count(experiment: Experiment, seeds: Sequence[int] | None = None, only: Sequence[str] = ()) -> int:
    """How many runs :func:`plan_runs` would plan, without resolving any (a cell per --only name at most)."""
    points = math.prod(len(values) for field, values in experiment.grid.items() if field != "seed")
    cells = len(experiment.variants) * points
    return (min(cells, len(set(only))) if only else cells) * max(len(seeds or experiment.grid.get("seed", [])), 1)


def _mapping(value: Any, path: Path, key: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: key '{key}' = {value!r}; expected a mapping of field: value")
    return {str(k).replace("-", "_"): v for k, v in value.items()}


def _variant(item: Any, path: Path, index: int) -> tuple[str, dict[str, Any]]:
    if not isinstance(item, dict) or set(item) - {"name", "set"} or not isinstance(item.get("name"), str):
        raise ConfigError(f"{path}: cells[{index}] = {item!r}; expected {{name: NAME, set: {{field: value}}}}")
    settings = _mapping(item.get("set", {}), path, f"cells[{index}].set")
    check_known_fields(settings, f"{path}: cells[{index}]")
    return item["name"], settings


def plan_runs(
    experiment: Experiment,
    out: Path,
    overrides: Sequence[str] = (),
    seeds: Sequence[int] | None = None,
    only: Sequence[str] = (),
) -> list[PlannedRun]:
    """Every (cell, seed) of the experiment as a resolved config and its run directory, seed by seed in grid
    order."""
    if seeds:
        _refuse_repeats(list(seeds), f"--seeds {','.join(map(str, seeds))}")
    seed_values = list(seeds) if seeds else experiment.grid.get("seed", [])
    command_line = parse_overrides(list(overrides))
    check_known_fields(command_line, "--set")
    cells = _cells(experiment)
    _refuse_shared_directories(experiment, [cell for cell, _, _ in cells], seed_values)
    if only:
        known = sorted(cell for cell, _, _ in cells)
        cells = [item for item in cells if item[0] in only]
        if not cells:
            raise ConfigError(
                f"--only {', '.join(only)}: no such cell in {experiment.source} (cells: {', '.join(known)})"
            )
    runs = []
    # Seed-major: an interrupted grid has every cell on its first seeds rather than some cells on all of them.
    for seed in seed_values or [None]:
        for cell, variant_settings, chosen in cells:
            values = {
                "engine": "batched",
                **experiment.settings,
                **variant_settings,
                **chosen,
                **command_line,
                "name": f"{experiment.name}/{cell}",
                "output_dir": str(out / "runs"),
            }
            config = _resolve(experiment, values if seed is None else {**values, "seed": seed})
            runs.append(PlannedRun(cell, config.seed, config, out / "runs" / f"{slug(cell)}__seed{config.seed}"))
    return runs


def _cells(experiment: Experiment) -> list[tuple[str, dict[str, Any], dict[str, Any]]]:
    """Every cell: its name, its variant's settings and its point of the grid (the seed aside)."""
    grid = {field: values for field, values in experiment.grid.items() if field != "seed"}
    return [
        (cell_name(variant, chosen), variant_settings, chosen)
        for variant, variant_settings in experiment.variants
        for chosen in (dict(zip(grid, point)) for point in itertools.product(*grid.values()))
    ]


def planned_pairs(experiment: Experiment, seeds: Sequence[int] | None = None) -> list[tuple[str, int | None]]:
    """Every (cell, seed) the experiment plans, in :func:`plan_runs`' order, without resolving a config; the seed
    is None where the grid names none (each cell then runs once, at its config's seed)."""
    seed_values = list(seeds) if seeds else experiment.grid.get("seed", [])
    return [(cell, seed) for seed in seed_values or [None] for cell, _, _ in _cells(experiment)]


def _refuse_shared_directories(experiment: Experiment, cells: list[str], seeds: Sequence[int]) -> None:
    """Two cells whose names make one directory name would share their runs' directories."""
    owners: dict[str, str] = {}
    for cell in cells:
        other = owners.setdefault(slug(cell), cell)
        if other != cell:
            seed = f"seed{seeds[0]}" if seeds else "seed<k>"
            raise ConfigError(
                f"{experiment.source}: cells {other!r} and {cell!r} both map to run directory "
                f"runs/{slug(cell)}__{seed}; rename one (a directory name keeps letters, digits, "
                f"'.', '_', '=', '-')"
            )


def _resolve(experiment: Experiment, values: dict[str, Any]) -> ExperimentConfig:
    try:
        return load_config(experiment.base, settings=values)
    except ConfigError as error:
        raise ConfigError(f"{experiment.source}: {error}") from None


def cell_name(variant: str, chosen: dict[str, Any]) -> str:
    """``fedora``, ``fedora local_epochs=5``, ``no-decay fed-a``: the variant, the algorithm, then other fields."""
    parts = [variant] if variant else []
    if "algorithm" in chosen:
        parts.append(str(chosen["algorithm"]))
    parts += [f"{field}={_text(value)}" for field, value in chosen.items() if field != "algorithm"]
    return " ".join(parts) or "default"


def _text(value: Any) -> str:
    if isinstance(value, dict):
        return ",".join(f"{k}{v}" for k, v in value.items())
    return str(value)


def slug(cell: str) -> str:
    return SLUG_PATTERN.sub("_", cell)


def run_state(run: PlannedRun) -> str:
    """``finished`` / ``failed`` (a summary exists), ``partial`` (started, no summary) or ``new``; a run directory
    whose config differs from the plan is refused, naming the fields."""
    config_file = run.run_dir / "config.yaml"
    differing = recorded_differences(run.run_dir, run.config)
    if differing:
        raise ConfigError(
            f"{config_file}: this run was made with other values of field(s) {', '.join(differing)} "
            "than the experiment now gives; use another --out, or delete that run directory"
        )
    summary = read_summary(run.run_dir)
    if summary is not None:
        return str(summary.get("status", "finished"))
    return "partial" if config_file.is_file() else "new"


RunFunction = Callable[[ExperimentConfig, Path, str], None]
GroupFunction = Callable[[list[PlannedRun], list[str]], None]  # runs trained together, their labels


def run_experiment(
    runs: list[PlannedRun],
    execute: RunFunction,
    on_result: Callable[[], None],
    progress: Callable[[str], None] = print,
    together: int = 1,
    execute_together: GroupFunction | None = None,
) -> dict[str, int]:
    """Run what is not done yet, in order; ``execute(config, run_dir, label)`` runs one (the CLI's own run
    path; ``label`` prefixes its lines), ``on_result`` rewrites the report after each run or group. With
    ``together`` > 1, up to that many federations on the batched engine that can share one computation
    (:func:`~common.runs.engine.together_key`) run as one group through ``execute_together(runs, labels)``.
    Returns the count of runs by outcome."""
    states = [run_state(run) for run in runs]  # every stale directory is refused before anything runs
    todo = [run for run, state in zip(runs, states) if state in ("new", "partial")]
    counts = {"skipped": len(runs) - len(todo), "finished": 0, "failed": 0}
    progress(
        f"{len(runs)} runs in {len({run.cell for run in runs})} cells: {counts['skipped']} already done, "
        f"{len(todo)} to run"
    )
    groups = run_groups(todo, together if execute_together is not None else 1)
    done, started_all = 0, time.monotonic()
    for group in groups:
        labels = [f"[{done + offset}/{len(todo)}] {run.cell}, seed {run.seed}" for offset, run in enumerate(group, 1)]
        for label, run in zip(labels, group):
            progress(f"{label}: {run.run_dir}")
        started = time.monotonic()
        if len(group) == 1:
            execute(group[0].config, group[0].run_dir, labels[0])
        else:
            assert execute_together is not None  # run_groups makes groups only when it is given
            execute_together(group, labels)
        took = time.monotonic() - started
        done += len(group)
        on_result()
        left = len(todo) - done
        eta = f"; about {_duration(left * (time.monotonic() - started_all) / done)} left" if left else ""
        for label, run in zip(labels, group):
            outcome = run_state(run)
            counts["finished" if outcome == "finished" else "failed"] += 1
            together_note = f" (together with {len(group) - 1} more)" if len(group) > 1 else ""
            progress(f"{label}: {outcome} in {_duration(took)}{together_note}{eta}")
    return counts


def run_groups(todo: list[PlannedRun], together: int) -> list[list[PlannedRun]]:
    """The runs in plan order, as groups of up to ``together`` batched-engine federations that share a model
    and an objective (one computation each); every other run is a group of its own."""
    groups: list[list[PlannedRun]] = []
    open_groups: dict[tuple[Any, ...], list[PlannedRun]] = {}
    for run in todo:
        config = run.config
        if together < 2 or config.engine != "batched" or not config.federated:
            groups.append([run])
            continue
        key = together_key(config)
        group = open_groups.get(key)
        if group is None or len(group) >= together:
            group = open_groups[key] = []
            groups.append(group)
        group.append(run)
    return groups


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
