"""``fedora report``: finished runs grouped into cells, their scores over seeds, and the figures.

A cell is the runs that differ only in their seed (an experiment names its cells; loose runs are grouped
by their config). For each cell: the final and the best normalized score of the federated (or baseline)
policy as mean ± std over seeds (std over seeds, ddof 0, as CORL reports), the interquartile mean with
a 95% stratified-bootstrap interval (rliable), the final success rate where the task has one, and the
wall time (the sum of its rounds' ``round_wall_s``). The individual baseline is also reported per behaviour
level. Outputs, each written atomically: ``results.json``, ``report.md``, ``curves.png`` (mean line, std band
over seeds) and, where
FEDORA-style weights exist, ``weights_by_level.png`` (client weights and local decay averaged per
behaviour level, the paper's Fig. 10).
"""

from __future__ import annotations

import json
import math
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from common.figures import pyplot
from common.files import write_json, write_with
from common.runs.config import ALGORITHM_PRESETS, ALGORITHMS, ConfigError
from common.runs.recorder import read_metric_rows
from common.runs.rundir import read_summary
from common.tasks.base import ALGORITHM_COLOURS, LEVEL_COLOURS

# Fields that differ between the seeds of one cell, or only say where a run lives.
PER_RUN_FIELDS = ("seed", "output_dir", "data_dir", "partition_dir")
BOOTSTRAP_REPS = 2000
# Fewer seeds give no interval: with 2 the stratified bootstrap's 95% interval is just [min, max] of the two.
MIN_INTERVAL_SEEDS = 3
INTERVAL_NOTE = (
    f"An IQM's 95% interval is printed only for {MIN_INTERVAL_SEEDS} seeds or more: with 2, the stratified "
    "bootstrap returns just the two values, [min, max]."
)
PRIVACY_NOTE = (
    "ε: the client-level (ε, δ)-DP of the released policy after the run's rounds (summary.json `dp`, "
    "dp-accounting's RDP accountant); none: clipped without noise, no guarantee; blank: no DP."
)
LATE_FRACTION = 0.25  # a run's last quarter of rounds: its late score averages the evaluations there
LATE_NOTE = (
    "Last-quarter mean: each seed's evaluations in the last quarter of its rounds (the final one included), "
    "averaged, then mean ± std over seeds; a single evaluation's few episodes can swing by tens of points from "
    "one evaluated round to the next."
)
WALL_NOTE = (
    "Wall time / run: the sum of its rounds' wall-clock time, on its machine beside whatever else ran there; "
    "runs trained together (`fedora experiment --together`) share each round, so each shows the group's time."
)
Warn = Callable[[str], None]


def warn_on_stderr(message: str) -> None:
    print(f"fedora: warning: {message}", file=sys.stderr)


PRESET_SWITCHES = {switch for preset in ALGORITHM_PRESETS.values() for switch in preset}


@dataclass(frozen=True)
class FinishedRun:
    run_dir: Path
    config: dict[str, Any]
    summary: dict[str, Any]
    rows: list[dict[str, Any]]

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    def round_seconds(self) -> float:
        """The run's rounds' wall time (metrics.csv ``round_wall_s``), which a resumed run keeps whole."""
        return float(sum(float(row.get("round_wall_s", 0.0)) for row in self.rows))

    def curve(self, column: str = "normalized_score") -> dict[int, float]:
        return {int(row["round"]): float(row[column]) for row in self.rows if isinstance(row.get(column), float | int)}

    def late_score(self) -> float:
        """The mean normalized score of the evaluations in the run's last quarter of rounds (the final one too)."""
        start = (1 - LATE_FRACTION) * int(self.summary.get("rounds", 0))
        late = [score for server_round, score in self.curve().items() if server_round > start]
        return float(np.mean(late)) if late else math.nan


def find_runs(paths: Sequence[Path], warn: Warn = warn_on_stderr) -> list[FinishedRun]:
    """Every run directory with a summary among ``paths`` (runs, or directories holding runs at any depth)."""
    found: dict[Path, FinishedRun] = {}
    for path in map(Path, paths):
        if not path.is_dir():
            raise ConfigError(f"{path}: no such run or experiment directory")
        candidates = (
            [path]
            if (path / "summary.json").is_file()
            else sorted(summary.parent for summary in path.rglob("summary.json"))
        )
        for run_dir in candidates:
            if run_dir.resolve() not in found:
                found[run_dir.resolve()] = load_run(run_dir, warn)
    if not found:
        raise ConfigError(f"{', '.join(map(str, paths))}: no finished run (a run directory has summary.json)")
    return list(found.values())


def load_run(run_dir: Path, warn: Warn = warn_on_stderr) -> FinishedRun:
    """A finished run's files; a damaged config or summary is one error naming it, damaged metrics rows a warning."""
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise ConfigError(f"{run_dir}: has summary.json but no config.yaml")
    try:
        config = yaml.safe_load(config_file.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ConfigError(f"{config_file}: not a readable config ({' '.join(str(error).split())})") from None
    if not isinstance(config, dict) or not isinstance(config.get("seed", 0), int):
        raise ConfigError(f"{config_file}: expected a run's config, a mapping of field: value with a whole seed")
    summary = read_summary(run_dir) or {}
    score = summary.get("final_normalized_score")
    if summary.get("status", "finished") == "finished" and not (
        isinstance(score, int | float) and math.isfinite(score)
    ):
        raise ConfigError(
            f"{run_dir / 'summary.json'}: a finished run's summary without a finite final_normalized_score ({score!r})"
        )
    rows, damaged = read_metric_rows(run_dir / "metrics.csv")
    if damaged:
        warn(f"{run_dir / 'metrics.csv'}: left out damaged line(s) {', '.join(map(str, damaged[:5]))}")
    return FinishedRun(run_dir, config, summary, rows)


def group_cells(runs: list[FinishedRun], warn: Warn = warn_on_stderr) -> dict[str, list[FinishedRun]]:
    """Runs grouped by their config without the per-run fields, named by the config's ``name`` (an experiment
    writes ``<experiment>/<cell>``), made unique by the fields that tell same-named groups apart. A cell counts
    each seed once: of two runs of one (cell, seed), say two copies of an experiment, the first by path counts."""
    groups: dict[str, list[FinishedRun]] = {}
    for run in sorted(runs, key=lambda r: (str(r.config.get("name")), r.seed, str(r.run_dir))):
        key = json.dumps({k: v for k, v in run.config.items() if k not in PER_RUN_FIELDS}, sort_keys=True)
        members = groups.setdefault(key, [])
        twin = next((member for member in members if member.seed == run.seed), None)
        if twin is None:
            members.append(run)
        else:
            warn(f"{run.config.get('name')} seed {run.seed}: {run.run_dir} repeats {twin.run_dir}; counted once")
    named: dict[str, list[FinishedRun]] = {}
    for members in groups.values():
        config = members[0].config
        name = planned_cell(members[0])
        same_name = [g[0].config for g in groups.values() if str(g[0].config.get("name")) == str(config.get("name"))]
        if len(same_name) > 1:
            differing = [k for k in config if k not in PER_RUN_FIELDS and any(o.get(k) != config[k] for o in same_name)]
            if "algorithm" in differing:  # the algorithm names its preset's switches too
                differing = [k for k in differing if k not in PRESET_SWITCHES]
            name += " (" + ", ".join(f"{k}={config[k]}" for k in differing) + ")"
        named[name] = sorted(members, key=lambda r: r.seed)
    return named


def planned_cell(run: FinishedRun) -> str:
    """The cell the run was planned as: its config's name without the experiment (``EXPERIMENT/CELL``)."""
    return str(run.config.get("name", "run")).split("/", 1)[-1]


def unfinished_runs(planned: Sequence[tuple[str, int | None]], runs: Sequence[FinishedRun]) -> list[dict[str, Any]]:
    """The planned (cell, seed)s that no run with a summary answers, a ``{"cell", "seeds"}`` per cell in the
    plan's order (a list: results.json keeps it so); a seed of None (a grid without seeds) is answered by any run
    of its cell."""
    done = {(planned_cell(run), run.seed) for run in runs}
    done_cells = {cell for cell, _ in done}
    missing: dict[str, list[int | None]] = {}
    for cell, seed in planned:
        if (cell, seed) not in done and not (seed is None and cell in done_cells):
            missing.setdefault(cell, []).append(seed)
    return [{"cell": cell, "seeds": seeds} for cell, seeds in missing.items()]


def stats(per_seed: dict[int, float]) -> dict[str, Any]:
    values = np.array(list(per_seed.values()), dtype=np.float64)
    return {
        "mean": float(values.mean()),
        "std": float(values.std()),
        "per_seed": {str(k): v for k, v in per_seed.items()},
    }


def iqm_interval(values: Sequence[float]) -> dict[str, float]:
    """IQM over seeds with its 95% stratified-bootstrap interval (rliable)."""
    from rliable import library as rly  # with its arch and scipy, seconds to import: only reports pay it
    from rliable import metrics as rly_metrics

    scores = np.asarray(values, dtype=np.float64)[:, None]  # runs x tasks
    point, interval = rly.get_interval_estimates(
        {"cell": scores}, lambda x: np.array([rly_metrics.aggregate_iqm(x)]), reps=BOOTSTRAP_REPS
    )
    return {"iqm": float(point["cell"][0]), "low": float(interval["cell"][0][0]), "high": float(interval["cell"][1][0])}


def cell_result(name: str, runs: list[FinishedRun], warn: Warn = warn_on_stderr) -> dict[str, Any]:
    finished = [run for run in runs if run.summary.get("status", "finished") == "finished"]
    config = {k: v for k, v in runs[0].config.items() if k not in PER_RUN_FIELDS}
    result: dict[str, Any] = {
        "name": name,
        "algorithm": config.get("algorithm"),
        "task": config.get("task"),
        "config": config,
        "seeds": [run.seed for run in finished],
        "failed_seeds": {str(run.seed): run.summary.get("reason", "") for run in runs if run not in finished},
        "rounds": max((int(run.summary.get("rounds", 0)) for run in finished), default=0),
        "wall_time_s": stats({run.seed: run.round_seconds() for run in runs}),
        "run_dirs": [str(run.run_dir) for run in runs],
    }
    if not finished:
        return result
    result["final_normalized_score"] = stats(
        {run.seed: float(run.summary["final_normalized_score"]) for run in finished}
    )
    for run in finished:
        if not run.curve():
            warn(f"{run.run_dir}: metrics.csv holds no evaluated round, so its best score is unknown (null)")
    result["best_normalized_score"] = stats({run.seed: max(run.curve().values(), default=math.nan) for run in finished})
    result["late_normalized_score"] = stats({run.seed: run.late_score() for run in finished})
    finals = [run.summary["final_normalized_score"] for run in finished]
    result["final_normalized_score_iqm"] = (
        iqm_interval(finals) if len(finals) >= MIN_INTERVAL_SEEDS else {"iqm": float(np.mean(finals))}
    )
    references = {json.dumps(run.summary.get("reference_returns"), sort_keys=True) for run in finished}
    if len(references) > 1:
        warn(f"cell {name}: its runs were normalized by different reference returns ({', '.join(references)})")
    result["reference_returns"] = finished[0].summary.get("reference_returns")
    result["behaviour_returns"] = finished[0].summary.get("behaviour_returns") or {}  # before it was recorded: {}
    budgets = {json.dumps(run.summary.get("dp"), sort_keys=True) for run in finished}
    if len(budgets) > 1:
        warn(f"cell {name}: its runs report different privacy budgets ({', '.join(budgets)})")
    if finished[0].summary.get("dp"):
        result["privacy"] = {key: finished[0].summary["dp"][key] for key in ("epsilon", "delta")}
    if all(run.summary.get("reports_success") for run in finished):
        result["final_success_rate"] = stats({run.seed: float(run.summary["final_success_rate"]) for run in finished})
    levels = sorted(
        {
            key.split("/", 1)[1]
            for run in finished
            for row in run.rows
            for key in row
            if key.startswith("normalized_score/")
        }
    )
    if levels:  # the individual baseline: each behaviour level's clients on their own
        result["by_level"] = {
            level: {
                "final_normalized_score": stats(
                    {run.seed: float(run.summary["final_normalized_score_by_level"][level]) for run in finished}
                ),
                "best_normalized_score": stats(
                    {run.seed: max(run.curve(f"normalized_score/{level}").values()) for run in finished}
                ),
            }
            for level in levels
        }
    result["curve"] = mean_curve([run.curve() for run in finished])
    weights = level_series(finished)
    if weights:
        result["weights_by_level"] = weights
    return result


def mean_curve(curves: list[dict[int, float]]) -> dict[str, list[float]]:
    """Mean and std over seeds at the rounds every seed evaluated."""
    rounds = sorted(set.intersection(*(set(curve) for curve in curves)))
    values = np.array([[curve[r] for r in rounds] for curve in curves], dtype=np.float64)
    return {"round": rounds, "mean": values.mean(0).tolist(), "std": values.std(0).tolist()}


def level_series(runs: list[FinishedRun]) -> dict[str, dict[str, dict[str, list[float]]]]:
    """For each of actor_weight and local_decay: per behaviour level, the mean over that level's clients in
    each round, then mean over seeds (rounds in which every seed has the level)."""
    series: dict[str, dict[str, dict[str, list[float]]]] = {}
    for field in ("actor_weight", "local_decay"):
        per_level: dict[str, list[dict[int, float]]] = {}
        for run in runs:
            levels = run.summary.get("client_levels") or {}
            by_level: dict[str, dict[int, list[float]]] = {}
            for row in run.rows:
                for key, value in row.items():
                    if key.startswith(f"{field}/") and isinstance(value, float | int):
                        level = levels.get(key.split("/", 1)[1], "clients")
                        by_level.setdefault(level, {}).setdefault(int(row["round"]), []).append(float(value))
            for level, rounds in by_level.items():
                per_level.setdefault(level, []).append({r: float(np.mean(v)) for r, v in rounds.items()})
        series[field] = {level: mean_curve(curves) for level, curves in per_level.items() if len(curves) == len(runs)}
    return series if any(series.values()) and _has_fedora_weights(runs) else {}


def _has_fedora_weights(runs: list[FinishedRun]) -> bool:
    return str(runs[0].config.get("weighting")) not in ("uniform", "dataset-size") or bool(
        runs[0].config.get("local_decay")
    )


def write_report(
    paths: Sequence[Path],
    out: Path,
    title: str,
    command: str,
    note: str = "",
    order: Sequence[str] = (),
    planned: Sequence[tuple[str, int | None]] = (),
    warn: Warn = warn_on_stderr,
) -> dict[str, Any]:
    """results.json, report.md and the figures for the runs under ``paths``, into ``out``; cells named in
    ``order`` (an experiment's grid order) first, in that order, the rest by algorithm (as ALGORITHMS lists
    them: FEDORA, its variants, the baselines), then name. ``planned``: the (cell, seed)s of the experiment the
    runs came from, so that a report of a grid still running says which of them it lacks."""
    runs = find_runs(paths, warn)
    grouped = group_cells(runs, warn)
    rank = {name: index for index, name in enumerate(order)}
    algorithms = {name: index for index, name in enumerate(ALGORITHMS)}

    def position(name: str) -> tuple[int, int, str]:
        algorithm = str(grouped[name][0].config.get("algorithm"))
        return rank.get(name, len(rank)), algorithms.get(algorithm, len(algorithms)), name

    names = sorted(grouped, key=position)
    cells = [json_safe(cell_result(name, grouped[name], warn)) for name in names]
    results = {
        "title": title,
        "command": command,
        "note": note,
        "made": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "cells": cells,
        "planned_runs": len(planned),
        "unfinished": unfinished_runs(planned, runs),
    }
    out.mkdir(parents=True, exist_ok=True)
    figures = [
        name
        for name, made in (
            ("curves.png", plot_curves(cells, out / "curves.png")),
            ("weights_by_level.png", plot_weights(cells, out / "weights_by_level.png")),
        )
        if made
    ]
    write_json(out / "results.json", results)
    write_with(out / "report.md", lambda stream: stream.write(markdown(results, figures).encode()))
    return results


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as None: strict JSON has no NaN (the warning is the caller's)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    return value


def markdown(results: dict[str, Any], figures: Sequence[str]) -> str:
    lines = [f"# {results['title']}", "", f"Made by `{results['command']}` ({results['made']}).", ""]
    if results.get("note"):
        lines += [results["note"], ""]
    progress = progress_line(results)
    if progress:
        lines += [progress, ""]
    lines += [results_table(results["cells"]), ""]
    levels = levels_table(results["cells"])
    if levels:
        lines += [levels, ""]
    references = references_lines(results["cells"])
    if references:
        lines += ["The reference returns the runs were normalized by (docs/tasks.md names the behaviours):"]
        lines += ["", *references, ""]
    lines += [f"![{name}]({name})" for name in figures]
    return "\n".join(lines) + "\n"


def results_table(cells: list[dict[str, Any]]) -> str:
    """One row per cell (and per behaviour level of the individual baseline): scores over seeds."""
    success = any("final_success_rate" in cell for cell in cells)
    private = any("privacy" in cell for cell in cells)
    late = any("late_normalized_score" in cell for cell in cells)  # results.json made before it: no column
    header = ["cell", "seeds", "rounds", "final score", "best score"]
    header += ["last-quarter mean"] if late else []
    header += ["final IQM [95% CI]"]
    header += ["final success"] if success else []
    header += ["ε (δ)"] if private else []
    header += ["wall time / run"]
    rows = []
    for cell in cells:
        if "final_normalized_score" not in cell:
            rows.append([cell["name"], "0 finished"] + [""] * (len(header) - 2))
            continue
        row = [
            cell["name"],
            _seeds(cell),
            str(cell["rounds"]),
            _pm(cell["final_normalized_score"]),
            _pm(cell["best_normalized_score"]),
            *([_pm(cell["late_normalized_score"]) if "late_normalized_score" in cell else ""] if late else []),
            _iqm(cell),
        ]
        row += (
            [_pm(cell["final_success_rate"], percent=True) if "final_success_rate" in cell else ""] if success else []
        )
        row += [_budget(cell.get("privacy"))] if private else []
        row += [f"{cell['wall_time_s']['mean']:.0f} s"]
        rows.append(row)
        for level, scores in cell.get("by_level", {}).items():
            rows.append(
                [
                    f"{cell['name']} [{level} clients]",
                    _seeds(cell),
                    str(cell["rounds"]),
                    _pm(scores["final_normalized_score"]),
                    _pm(scores["best_normalized_score"]),
                ]
                + [""] * (len(header) - 5)
            )
    table = _markdown_table(header, rows)
    few_seeds = any(0 < len(cell["seeds"]) < MIN_INTERVAL_SEEDS for cell in cells)
    notes = [
        *([LATE_NOTE] if late else []),
        *([INTERVAL_NOTE] if few_seeds else []),
        *([PRIVACY_NOTE] if private else []),
        WALL_NOTE,
    ]
    return table + "".join(f"\n\n{note}" for note in notes)


def levels_table(cells: list[dict[str, Any]]) -> str:
    """The numbers behind weights_by_level.png: per cell and behaviour level, a client's mean actor weight in
    the first and the last round, and its local decay in the last (mean ± std over seeds); empty without
    FEDORA-style weights."""
    rows = []
    for cell in cells:
        series = cell.get("weights_by_level") or {}
        weights, decays = series.get("actor_weight", {}), series.get("local_decay", {})
        for level in sorted(set(weights) | set(decays)):
            weight, decay = weights.get(level), decays.get(level)
            rows.append(
                [
                    cell["name"],
                    level,
                    _at(weight, 0, len(cell["seeds"])),
                    _at(weight, -1, len(cell["seeds"])),
                    _at(decay, -1, len(cell["seeds"])),
                ]
            )
    if not rows:
        return ""
    header = ["cell", "level", "actor weight, first round", "actor weight, last round", "local decay, last round"]
    table = _markdown_table(header, rows)
    return (
        "A client's weights and local decay, averaged over the clients of its behaviour level, then over seeds "
        f"(mean ± std; the rounds every seed has):\n\n{table}"
    )


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join("| " + " | ".join(row) + " |" for row in [header, ["---"] * len(header), *rows])


def _at(curve: dict[str, list[float]] | None, index: int, seeds: int) -> str:
    """The mean at one round, ± std only over two seeds or more (as `_pm`)."""
    if not curve or not curve["round"]:
        return ""
    spread = f" ± {curve['std'][index]:.3f}" if seeds > 1 else ""
    return f"{curve['mean'][index]:.3f}{spread} (round {curve['round'][index]})"


def _budget(privacy: dict[str, Any] | None) -> str:
    """A cell's ε at its δ; none where it clipped without noise; blank without DP."""
    if privacy is None:
        return ""
    if privacy["epsilon"] is None:
        return f"none ({privacy['delta']:g})"
    return f"{privacy['epsilon']:.3g} ({privacy['delta']:g})"


def _iqm(cell: dict[str, Any]) -> str:
    """The IQM, with its interval only where there are seeds enough for one (older results.json hold one)."""
    iqm = cell["final_normalized_score_iqm"]
    if len(cell["seeds"]) < MIN_INTERVAL_SEEDS or iqm.get("low") is None:
        return f"{iqm['iqm']:.1f}"
    return f"{iqm['iqm']:.1f} [{iqm['low']:.1f}, {iqm['high']:.1f}]"


def references_lines(cells: list[dict[str, Any]]) -> list[str]:
    """Per task, the behaviour returns its scores are normalized by (0 = random, 100 = expert), and the return
    of each behaviour its clients' data came from (runs recorded before they were kept show none)."""
    by_task: dict[str, dict[str, Any]] = {}
    behaviours: dict[str, dict[str, Any]] = {}
    for cell in cells:
        if cell.get("reference_returns"):
            by_task.setdefault(str(cell["task"]), cell["reference_returns"])
            behaviours.setdefault(str(cell["task"]), {}).update(cell.get("behaviour_returns") or {})
    lines = []
    for task, refs in by_task.items():
        zero, hundred = _number(refs.get("random")), _number(refs.get("expert"))
        line = f"- {task}: normalized score 0 = return {zero}, 100 = return {hundred}"
        if behaviours[task]:
            line += "; the clients' behaviours: " + ", ".join(
                f"{level} {_number(value)}" for level, value in sorted(behaviours[task].items(), key=_by_return)
            )
        lines.append(line)
    return lines


def _by_return(item: tuple[str, Any]) -> tuple[float, str]:
    """Best behaviour first; a return that is not a number last."""
    value = item[1]
    return (-float(value) if isinstance(value, float | int) else math.inf), item[0]


def _number(value: Any) -> str:
    return f"{value:.1f}" if isinstance(value, float | int) else "none"


README_BLOCK = re.compile(r"(<!-- fedora report: (?P<dir>\S+) -->\n)(?P<body>.*?)(<!-- /fedora report -->)", re.S)


def readme_block(results: dict[str, Any]) -> str:
    """What a README shows of a report: the command that made it and its table."""
    progress = progress_line(results)
    return (
        f"`{results['command']}`\n\n" + (f"{progress}\n\n" if progress else "") + f"{results_table(results['cells'])}\n"
    )


def progress_line(results: dict[str, Any]) -> str:
    """Which of the experiment's planned runs the report lacks (a grid still running); "" when none."""
    missing: list[dict[str, Any]] = results.get("unfinished") or []
    if not missing:
        return ""
    planned = int(results["planned_runs"])
    done = planned - sum(len(cell["seeds"]) for cell in missing)
    cells = "; ".join(cell["cell"] + _seeds_named(cell["seeds"]) for cell in missing)
    return f"Partial: {done} of the {planned} runs its experiment file plans are here; not run to the end yet: {cells}."


def _seeds_named(seeds: list[int | None]) -> str:
    known = [str(seed) for seed in seeds if seed is not None]
    if not known:
        return ""
    return f" (seed{'s' if len(known) > 1 else ''} {', '.join(known)})"


def update_readme(readme: Path, root: Path) -> list[str]:
    """Rewrite every ``<!-- fedora report: DIR -->`` ... ``<!-- /fedora report -->`` block of ``readme`` from
    DIR/results.json (DIR relative to ``root``); returns the DIRs it rewrote."""
    text = readme.read_text()
    rewritten: list[str] = []

    def fill(match: re.Match) -> str:
        results_file = root / match["dir"] / "results.json"
        if not results_file.is_file():
            raise ConfigError(f"{readme}: block 'fedora report: {match['dir']}' names no results ({results_file})")
        rewritten.append(match["dir"])
        return match.group(1) + readme_block(json.loads(results_file.read_text())) + match.group(4)

    updated = README_BLOCK.sub(fill, text)
    write_with(readme, lambda stream: stream.write(updated.encode()))
    return rewritten


def _seeds(cell: dict[str, Any]) -> str:
    text = str(len(cell["seeds"]))
    return text + (f" ({len(cell['failed_seeds'])} failed)" if cell["failed_seeds"] else "")


def _pm(values: dict[str, Any], percent: bool = False) -> str:
    """Mean ± std over seeds; one seed's value alone, since a std over one seed says nothing."""
    if values["mean"] is None or values["std"] is None:
        return "n/a"
    number = "{:.0%}" if percent else "{:.1f}"
    if len(values.get("per_seed", ())) == 1:
        return number.format(values["mean"])
    return f"{number.format(values['mean'])} ± {number.format(values['std'])}"


def _colour(cell: dict[str, Any], cells: list[dict[str, Any]], index: int) -> str | None:
    """The algorithm's colour when no other cell shares the algorithm; else matplotlib's cycle."""
    shared = sum(c["algorithm"] == cell["algorithm"] for c in cells) > 1
    return f"C{index % 10}" if shared else ALGORITHM_COLOURS.get(str(cell["algorithm"]))


def plot_curves(cells: list[dict[str, Any]], path: Path) -> bool:
    drawn = [cell for cell in cells if cell.get("curve", {}).get("round")]
    if not drawn:
        return False
    figure, axis = pyplot().subplots(figsize=(7, 4.5))
    for index, cell in enumerate(drawn):
        rounds, mean, std = (np.array(cell["curve"][key]) for key in ("round", "mean", "std"))
        colour = _colour(cell, drawn, index)
        axis.plot(rounds, mean, color=colour, label=f"{cell['name']} ({len(cell['seeds'])} seeds)")
        axis.fill_between(rounds, mean - std, mean + std, color=colour, alpha=0.15, linewidth=0)
    axis.set(
        xlabel="round",
        ylabel="normalized score (mean, band: ± std over seeds)",
        title=f"{drawn[0]['task']}: the learned policy over the rounds",
    )
    axis.grid(alpha=0.3)
    axis.legend(fontsize="small")
    _save(figure, path)
    return True


def plot_weights(cells: list[dict[str, Any]], path: Path) -> bool:
    drawn = [cell for cell in cells if cell.get("weights_by_level")][:6]
    if not drawn:
        return False
    figure, axes = pyplot().subplots(len(drawn), 2, figsize=(11, 3.2 * len(drawn)), squeeze=False)
    for row, cell in zip(axes, drawn):
        for axis, field, label in (
            (row[0], "actor_weight", "actor weight $w_i$"),
            (row[1], "local_decay", "local-loss weight (decay)"),
        ):
            for level, curve in cell["weights_by_level"].get(field, {}).items():
                rounds, mean, std = (np.array(curve[key]) for key in ("round", "mean", "std"))
                axis.plot(rounds, mean, color=LEVEL_COLOURS.get(level), label=level)
                axis.fill_between(
                    rounds, mean - std, mean + std, color=LEVEL_COLOURS.get(level), alpha=0.15, linewidth=0
                )
            axis.set(xlabel="round", ylabel=label, title=f"{cell['name']}: mean per level (band: ± std over seeds)")
            axis.grid(alpha=0.3)
        row[0].legend(fontsize="small")
    _save(figure, path)
    return True


def _save(figure: Any, path: Path) -> None:
    figure.tight_layout()
    write_with(path, lambda stream: figure.savefig(stream, format="png", dpi=110))
    pyplot().close(figure)
