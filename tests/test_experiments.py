"""Experiment grids, reports, and the appendix's extra baselines (reward weightings, data rebalancing)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.aggregation import client_weights
from common.algorithm.rebalancing import return_weighted_probabilities
from common.data.transitions import TransitionDataset
from common.runs.config import ALGORITHM_PRESETS, ConfigError, load_config, offline_steps_per_round, to_dict, to_yaml
from common.runs.experiment import (
    PACKAGED_EXPERIMENTS,
    load_experiment,
    packaged_experiment,
    plan_runs,
    planned_pairs,
    run_state,
)
from common.runs.results import (
    INTERVAL_NOTE,
    PRIVACY_NOTE,
    README_BLOCK,
    WALL_NOTE,
    FinishedRun,
    cell_result,
    iqm_interval,
    markdown,
    progress_line,
    readme_block,
    results_table,
    stats,
    unfinished_runs,
)
from fedora_server.cli import main

FINITE = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


# --- reward-based weightings (appendix Fig. 16) ---


def test_reward_average_and_normalized_weights_follow_the_appendix():
    rewards = [3.6, 3.11, 3.6, 3.11]  # the appendix's expert and medium mean rewards: nearly uniform
    average = client_weights([0.0] * 4, [5000] * 4, 0.1, "reward-average", mean_rewards=rewards)
    np.testing.assert_allclose(average, np.array(rewards) / sum(rewards))
    normalized = client_weights([0.0] * 4, [5000] * 4, 0.1, "reward-normalized", mean_rewards=rewards)
    np.testing.assert_allclose(normalized, [0.5, 0.0, 0.5, 0.0])  # p_i = (R_i - R_min) / (R_max - R_min)
    equal = client_weights([0.0] * 3, [1, 2, 3], 0.1, "reward-normalized", mean_rewards=[2.0] * 3)
    np.testing.assert_allclose(equal, [1 / 3] * 3)
    with pytest.raises(ValueError, match="positive mean rewards"):
        client_weights([0.0] * 2, [1, 1], 0.1, "reward-average", mean_rewards=[1.0, -0.5])


@settings(max_examples=200, deadline=None)
@given(st.lists(FINITE, min_size=1, max_size=30))
def test_reward_normalized_weights_are_a_distribution_for_any_reported_rewards(rewards):
    weights = client_weights([0.0] * len(rewards), [1] * len(rewards), 0.1, "reward-normalized", mean_rewards=rewards)
    assert np.all(np.isfinite(weights)) and np.all(weights >= 0)
    assert weights.sum() == pytest.approx(1.0)


def test_reward_weightings_are_fedora_with_only_the_weights_changed():
    for algorithm, weighting in (("fedora-ravg", "reward-average"), ("fedora-rc", "reward-normalized")):
        preset = ALGORITHM_PRESETS[algorithm]
        assert preset == {**ALGORITHM_PRESETS["fedora"], "weighting": weighting}
    assert ALGORITHM_PRESETS["fedora-paper"] == {**ALGORITHM_PRESETS["fedora"], "previous_proximal": 0.0}


# --- return-weighted rebalancing (appendix Fig. 15) ---


def episodes_dataset(returns_and_lengths: list[tuple[float, int]]) -> TransitionDataset:
    rewards, terminals = [], []
    for episode_return, length in returns_and_lengths:
        rewards += [episode_return / length] * length
        terminals += [0.0] * (length - 1) + [1.0]
    n = len(rewards)
    zeros = np.zeros((n, 2), dtype=np.float32)
    return TransitionDataset(
        zeros,
        zeros[:, :1],
        np.array(rewards, dtype=np.float32),
        zeros,
        np.array(terminals, dtype=np.float32),
        np.zeros(n, dtype=np.float32),
    )


def test_rebalancing_leans_to_the_better_episodes_and_keeps_every_transition():
    data = episodes_dataset([(0.0, 3), (10.0, 2), (5.0, 4)])
    p = return_weighted_probabilities(data, temperature=0.1)
    assert p.sum() == pytest.approx(1.0) and np.all(p > 0)
    worst, best, middle = p[0], p[3], p[5]
    assert best / worst == pytest.approx(np.exp(1.0 / 0.1))
    assert middle / worst == pytest.approx(np.exp(0.5 / 0.1), rel=1e-5)
    np.testing.assert_allclose(return_weighted_probabilities(data, temperature=1e9), np.full(9, 1 / 9))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(FINITE, st.integers(1, 20)), min_size=1, max_size=15), st.floats(1e-3, 1e3))
def test_rebalancing_is_a_distribution_for_any_episode_returns(episodes, temperature):
    data = episodes_dataset(episodes)
    p = return_weighted_probabilities(data, temperature)
    assert np.all(np.isfinite(p)) and np.all(p >= 0) and p.sum() == pytest.approx(1.0)
    best_episode = int(np.argmax(data.episode_returns()))
    assert p[sum(length for _, length in episodes[:best_episode])] == p.max()


def test_offline_baselines_take_their_own_budget_or_a_clients_k():
    default = load_config("pendulum", ["algorithm=centralized"])
    assert offline_steps_per_round(default) == 20 * (2000 // 256)
    budget = load_config("pendulum", ["algorithm=centralized", "offline_steps=500000", "rounds=30"])
    assert offline_steps_per_round(budget) == 16667


# --- experiment files ---


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_every_packaged_experiment_plans_into_valid_configs(tmp_path):
    files = sorted(PACKAGED_EXPERIMENTS.glob("*.yaml"))
    assert len(files) >= 15
    for file in files:
        experiment = load_experiment(file.stem)
        runs = plan_runs(experiment, tmp_path / file.stem)
        assert runs and all(run.config.engine == "batched" for run in runs)
        assert len({run.run_dir for run in runs}) == len(runs), file
        assert experiment.note, f"{file}: says whether it ran here and how long it takes"


def test_a_field_is_set_by_base_then_set_then_cell_then_grid_then_the_command_line(tmp_path):
    experiment = load_experiment(
        write(
            tmp_path / "e.yaml",
            """
name: order
base: pendulum
set: {rounds: 7, local_epochs: 3, decay_rate: 0.9}
cells: [{name: fast, set: {local_epochs: 2, tau: 0.01}}, {name: slow, set: {}}]
grid: {algorithm: [fedora, fed-a], tau: [0.02], seed: [4, 5]}
""",
        )
    )
    runs = plan_runs(experiment, tmp_path / "out", overrides=["decay_rate=0.5"])
    assert [(run.cell, run.seed) for run in runs[:4]] == [
        ("fast fedora tau=0.02", 4),
        ("fast fed-a tau=0.02", 4),
        ("slow fedora tau=0.02", 4),
        ("slow fed-a tau=0.02", 4),
    ]
    first = runs[0].config
    assert (first.rounds, first.local_epochs, first.tau, first.decay_rate) == (7, 2, 0.02, 0.5)
    assert first.transitions_per_client == 2000 and first.task == "pendulum"  # from the base config
    assert runs[2].config.local_epochs == 3
    assert runs[0].run_dir == tmp_path / "out" / "runs" / "fast_fedora_tau=0.02__seed4"
    assert [run.seed for run in plan_runs(experiment, tmp_path / "o", seeds=[9])] == [9] * 4
    only = plan_runs(experiment, tmp_path / "o", only=["slow fed-a tau=0.02"])
    assert [(run.cell, run.seed) for run in only] == [("slow fed-a tau=0.02", 4), ("slow fed-a tau=0.02", 5)]
    with pytest.raises(ConfigError, match="no such cell.*cells: fast fed-a"):
        plan_runs(experiment, tmp_path / "o", only=["nope"])


@pytest.mark.parametrize(
    "text, message",
    [
        ("name: x\nbogus: 1\n", "unknown key\\(s\\) bogus"),
        ("name: x\ngrid: {algorithm: fedora}\n", "grid field 'algorithm' = 'fedora'; expected a non-empty list"),
        ("name: x\ngrid: {rounds_: [1]}\n", "unknown field\\(s\\) rounds_"),
        ("name: x y\n", "key 'name'"),
        ("name: x\ncells: [{name: a, set: {}}, {name: a}]\n", "repeated names \\['a'\\]"),
        ("name: x\ngrid: {algorithm: [fedora, nope]}\n", "field 'algorithm' = 'nope'"),
    ],
)
def test_a_bad_experiment_file_is_one_error_naming_the_file_and_key(tmp_path, text, message):
    path = write(tmp_path / "bad.yaml", text)
    with pytest.raises(ConfigError, match=message) as error:
        plan_runs(load_experiment(path), tmp_path / "out")
    assert str(path) in str(error.value)


def test_a_run_directory_made_with_other_settings_is_refused_naming_the_fields(tmp_path):
    experiment = load_experiment(write(tmp_path / "e.yaml", "name: e\nbase: pendulum\ngrid: {seed: [0]}\n"))
    (run,) = plan_runs(experiment, tmp_path / "out")
    assert run_state(run) == "new"
    run.run_dir.mkdir(parents=True)
    (run.run_dir / "config.yaml").write_text(to_yaml(dataclasses.replace(run.config, rounds=run.config.rounds + 1)))
    with pytest.raises(ConfigError, match="other values of field\\(s\\) rounds"):
        run_state(run)


def test_a_run_made_before_a_field_existed_matches_a_plan_that_leaves_it_at_its_default(tmp_path):
    experiment = load_experiment(write(tmp_path / "e.yaml", "name: e\nbase: pendulum\ngrid: {seed: [0]}\n"))
    (run,) = plan_runs(experiment, tmp_path / "out")
    run.run_dir.mkdir(parents=True)
    older = {key: value for key, value in to_dict(run.config).items() if key not in ("attack", "dp")}
    (run.run_dir / "config.yaml").write_text(yaml.safe_dump(older))
    assert run_state(run) == "partial"
    attacked = dataclasses.replace(run.config, attack="sign-flip")
    with pytest.raises(ConfigError, match="other values of field\\(s\\) attack than"):
        run_state(dataclasses.replace(run, config=attacked))


# --- results ---


def test_scores_over_seeds_and_their_iqm_interval():
    summary = stats({0: 10.0, 1: 20.0, 2: 30.0, 3: 100.0})
    assert summary["mean"] == 40.0 and summary["std"] == pytest.approx(np.std([10, 20, 30, 100]))
    interval = iqm_interval([10.0, 20.0, 30.0, 100.0])
    assert interval["iqm"] == pytest.approx(25.0)  # the middle half: 20 and 30
    assert interval["low"] <= interval["iqm"] <= interval["high"]


def finished_runs(scores: list[float], references: dict[str, float]) -> list[FinishedRun]:
    return [
        FinishedRun(
            Path(f"run{seed}"),
            {"seed": seed, "algorithm": "fedora", "task": "hopper"},
            {"final_normalized_score": score, "reference_returns": references, "rounds": 2},
            [{"round": 2, "normalized_score": score, "round_wall_s": 1.0}],
        )
        for seed, score in enumerate(scores)
    ]


def test_an_interval_needs_three_seeds_and_the_report_names_the_references():
    references = {"random": 15.2, "expert": 3078.7}
    two = cell_result("two", finished_runs([60.0, 80.0], references))
    three = cell_result("three", finished_runs([60.0, 70.0, 80.0], references))
    assert two["final_normalized_score_iqm"] == {"iqm": 70.0}  # no [min, max] passed off as an interval
    assert {"low", "high"} <= set(three["final_normalized_score_iqm"])
    table = results_table([two, three])
    assert "| 70.0 |" in table and "70.0 [" in table and INTERVAL_NOTE in table
    assert INTERVAL_NOTE not in results_table([three]) and WALL_NOTE in results_table([three])
    report = markdown({"title": "t", "command": "c", "made": "now", "cells": [two, three]}, [])
    assert "- hopper: normalized score 0 = return 15.2, 100 = return 3078.7\n" in report  # none recorded: none said
    [run] = finished_runs([60.0], references)
    run.summary["behaviour_returns"] = {"expert": 3078.7, "medium": 985.6}
    stated = markdown({"title": "t", "command": "c", "made": "now", "cells": [cell_result("one", [run])]}, [])
    assert "100 = return 3078.7; the clients' behaviours: expert 3078.7, medium 985.6" in stated


def test_a_dp_cell_reports_its_epsilon_at_its_delta_and_a_plain_cell_none():
    references = {"random": 15.2, "expert": 3078.7}
    noised, clipped, plain = (finished_runs([60.0, 70.0], references) for _ in range(3))
    for run in noised:
        run.summary["dp"] = {"epsilon": 295.04, "delta": 1e-5, "noise_multiplier": 1.0}
    for run in clipped:
        run.summary["dp"] = {"epsilon": None, "delta": 1e-5, "noise_multiplier": 0.0}
    cells = [cell_result(name, runs) for name, runs in (("noised", noised), ("clipped", clipped), ("plain", plain))]
    table = results_table(cells)
    rows = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in table.splitlines()[2:5]}
    assert table.splitlines()[0].split(" | ")[-2] == "ε (δ)" and PRIVACY_NOTE in table
    assert rows["noised"][-2] == "295 (1e-05)" and rows["clipped"][-2] == "none (1e-05)" and rows["plain"][-2] == ""
    assert PRIVACY_NOTE not in results_table([cells[2]]) and "ε" not in results_table([cells[2]])
    noised[1].summary["dp"] = {"epsilon": 22112.0, "delta": 1e-5, "noise_multiplier": 0.1}
    warnings: list[str] = []
    cell_result("mixed", noised, warnings.append)
    assert any("different privacy budgets" in line for line in warnings)


def test_a_later_report_states_the_note_of_the_packaged_experiment_its_runs_came_from():
    planned = packaged_experiment(["fig1-hopper-reduced/fedora", "fig1-hopper-reduced/fed-a"])
    assert planned is not None and planned.note and planned.note == load_experiment("fig1-hopper-reduced").note
    assert packaged_experiment(["fig1-hopper-reduced/fedora", "fig5-turtlebot/fedora"]) is None  # two experiments
    assert packaged_experiment(["my-own/fedora"]) is packaged_experiment(["hopper-fedora"]) is None  # none packaged


def test_the_report_of_a_grid_still_running_names_the_planned_runs_it_lacks(tmp_path):
    experiment = load_experiment("fig7-ablations-reduced")
    planned = planned_pairs(experiment)
    assert len(planned) == 18 and planned[:2] == [("fed-a", 0), ("+weighted-actor", 0)]  # seed-major, as planned
    assert [(run.cell, run.seed) for run in plan_runs(experiment, tmp_path)] == planned
    runs = finished_runs([60.0, 70.0], {"random": 15.2, "expert": 3238.0})
    for run in runs:
        run.config["name"] = "fig7-ablations-reduced/fedora -decay"
    missing = unfinished_runs(planned, runs)
    assert [cell["cell"] for cell in missing] == [cell for cell, _ in planned[:9] if cell != "fedora -decay"]
    assert all(cell["seeds"] == [0, 1] for cell in missing)
    results = {
        "title": "t",
        "command": "c",
        "made": "now",
        "cells": [cell_result("fedora -decay", runs)],
        "planned_runs": 18,
        "unfinished": missing,
    }
    assert "| fedora -decay | 2 | 2 | 65.0 ± 5.0 |" in results_table(results["cells"])
    [alone] = finished_runs([60.0], {"random": 15.2, "expert": 3238.0})
    assert "| alone | 1 | 2 | 60.0 | 60.0 |" in results_table([cell_result("alone", [alone])])  # no ± over one seed
    line = progress_line(results)
    assert line.startswith("Partial: 2 of the 18 runs its experiment file plans are here")
    assert "fed-a (seeds 0, 1); +weighted-actor (seeds 0, 1);" in line
    assert line in markdown(results, []) and readme_block(results).startswith(f"`c`\n\n{line}\n\n| cell |")
    assert progress_line(json.loads(json.dumps(results, sort_keys=True))) == line  # as results.json keeps it
    complete = {**results, "unfinished": unfinished_runs(planned[-1:], runs), "planned_runs": 1}
    assert progress_line(complete) == "" and readme_block(complete).startswith("`c`\n\n| cell |")
    assert unfinished_runs([("fedora -decay", None)], runs) == []  # a grid without seeds: any seed answers


def test_a_cell_of_runs_normalized_by_different_references_warns():
    runs = finished_runs([60.0], {"random": 1.0, "expert": 2.0}) + finished_runs([70.0], {"random": 1.0, "expert": 3.0})
    runs[1].config["seed"] = 1
    warnings: list[str] = []
    cell_result("mixed", runs, warnings.append)
    assert any("different reference returns" in line for line in warnings)


# --- a real grid, end to end through the CLI ---

TINY = """
name: tiny
base: pendulum
set: {rounds: 2, eval_every: 1, eval_episodes: 1, final_eval_episodes: 1, local_epochs: 1,
      transitions_per_client: 300, hidden_sizes: [16, 16], batch_size: 64,
      client_mix: {expert: 1, degraded: 1}}
grid: {algorithm: [fedora-rc, td3bc-rb, individual, cql, iql], seed: [0, 1]}
note: a tiny grid
"""


def fedora(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", *args], env=env, capture_output=True, text=True, timeout=600
    )


def test_a_reader_that_leaves_early_stops_the_listing_quietly():
    # `fedora experiment X --list | head`: the pipe's read end is closed before anything is written.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        listing = subprocess.run(
            [sys.executable, "-m", "fedora_server.cli", "experiment", "fig1-hopper-300", "--list"],
            stdout=write_end,
            stderr=subprocess.PIPE,
            text=True,
            timeout=120,
        )
    finally:
        os.close(write_end)
    assert listing.returncode == 141 and "Traceback" not in listing.stderr, listing.stderr


def test_a_runs_late_score_averages_the_evaluations_of_its_last_quarter(tmp_path):
    from common.runs.results import FinishedRun

    rows = [{"round": r, "normalized_score": float(r)} if r % 10 == 0 else {"round": r} for r in range(1, 101)]
    run = FinishedRun(tmp_path, {"seed": 0}, {"rounds": 100}, rows)
    assert run.late_score() == pytest.approx((80 + 90 + 100) / 3)  # rounds 76-100 evaluated at 80, 90 and 100
    assert np.isnan(FinishedRun(tmp_path, {"seed": 0}, {"rounds": 100}, rows[:50]).late_score())


def test_the_report_tabulates_weights_and_decay_by_level():
    from common.runs.results import levels_table

    def curve(*means: float) -> dict[str, list[float]]:
        return {"round": [1, 2, 3][: len(means)], "mean": list(means), "std": [0.0, 0.01, 0.02][: len(means)]}

    fedora = {
        "name": "fedora",
        "seeds": [0, 1],
        "weights_by_level": {
            "actor_weight": {"expert": curve(0.25, 0.3, 0.4), "medium": curve(0.25, 0.2, 0.1)},
            "local_decay": {"expert": curve(1.0, 1.0, 0.9), "medium": curve(1.0, 0.8, 0.7)},
        },
    }
    table = levels_table([fedora, {"name": "fed-ac"}])  # a cell without FEDORA's weights has no rows
    rows = [line for line in table.splitlines() if line.startswith("| fed")]
    assert rows == [
        "| fedora | expert | 0.250 ± 0.000 (round 1) | 0.400 ± 0.020 (round 3) | 0.900 ± 0.020 (round 3) |",
        "| fedora | medium | 0.250 ± 0.000 (round 1) | 0.100 ± 0.020 (round 3) | 0.700 ± 0.020 (round 3) |",
    ]
    one_seed = levels_table([{**fedora, "seeds": [0]}])  # a std over one seed says nothing: none is printed
    assert "| fedora | expert | 0.250 (round 1) | 0.400 (round 3) | 0.900 (round 3) |" in one_seed.splitlines()
    assert levels_table([{"name": "fed-ac"}]) == ""


@pytest.mark.slow
def test_experiment_runs_the_grid_resumes_and_reports(tmp_path):
    env = {**os.environ, "FEDORA_DATA_DIR": str(tmp_path / "data")}
    file, out = write(tmp_path / "tiny.yaml", TINY), tmp_path / "out"
    first = fedora("experiment", str(file), "--out", str(out), env=env)
    assert first.returncode == 0, first.stderr
    assert "10 runs in 5 cells: 0 already done, 10 to run" in first.stdout
    assert "Gym has been unmaintained" not in first.stderr  # d3rlpy's old gym stays quiet
    results = json.loads((out / "results.json").read_text())
    cells = {cell["name"]: cell for cell in results["cells"]}
    assert list(cells) == ["fedora-rc", "td3bc-rb", "individual", "cql", "iql"]  # the file's order
    for cell in cells.values():
        assert cell["seeds"] == [0, 1] and cell["config"]["rounds"] == 2
        for key in ("final_normalized_score", "best_normalized_score"):
            per_seed = cell[key]["per_seed"]
            assert set(per_seed) == {"0", "1"} and cell[key]["mean"] == pytest.approx(np.mean(list(per_seed.values())))
        assert cell["best_normalized_score"]["mean"] >= cell["final_normalized_score"]["mean"] - 1e-9
        # 2 rounds: the last quarter holds only the final evaluation
        assert cell["late_normalized_score"]["per_seed"] == cell["final_normalized_score"]["per_seed"]
    summary = json.loads((out / "runs" / "fedora-rc__seed1" / "summary.json").read_text())
    assert cells["fedora-rc"]["final_normalized_score"]["per_seed"]["1"] == summary["final_normalized_score"]
    returns = summary["behaviour_returns"]  # the clients' levels, measured as the references are
    assert set(returns) == {"expert", "degraded"} and returns["expert"] == summary["reference_returns"]["expert"]
    assert summary["reference_returns"]["random"] < returns["degraded"] < returns["expert"]
    assert set(cells["individual"]["by_level"]) == {"expert", "degraded"}
    for algorithm in ("cql", "iql"):  # d3rlpy's, on the pooled data
        summary = json.loads((out / "runs" / f"{algorithm}__seed0" / "summary.json").read_text())
        assert summary["library"].startswith("d3rlpy ") and summary["steps_per_round"] == 4
    metrics = (out / "runs" / "fedora-rc__seed0" / "metrics.csv").read_text().splitlines()
    assert "dataset_mean_reward/client-000" in metrics[0]
    report = (out / "report.md").read_text()
    assert "a tiny grid" in report and "| individual [expert clients] | 2 |" in report
    assert "| fedora-rc | expert | " in report and "| fedora-rc | degraded | " in report  # weights by level
    assert f"the clients' behaviours: expert {returns['expert']:.1f}, degraded {returns['degraded']:.1f}" in report
    assert (out / "curves.png").stat().st_size > 0 and (out / "weights_by_level.png").stat().st_size > 0

    (out / "runs" / "td3bc-rb__seed1" / "summary.json").unlink()  # as if that run had been interrupted
    again = fedora("experiment", str(file), "--out", str(out), env=env)
    assert again.returncode == 0, again.stderr
    assert "9 already done, 1 to run" in again.stdout and "[1/1] td3bc-rb, seed 1" in again.stdout

    report_out = tmp_path / "report"
    made = fedora(
        "report",
        str(out / "runs" / "individual__seed0"),
        str(out / "runs" / "individual__seed1"),
        "--out",
        str(report_out),
        env=env,
    )
    assert made.returncode == 0, made.stderr
    assert json.loads((report_out / "results.json").read_text())["cells"][0]["seeds"] == [0, 1]
    assert results_table(json.loads((report_out / "results.json").read_text())["cells"]) in made.stdout


def test_every_results_table_in_the_readme_and_docs_is_the_one_its_committed_results_make():
    root = Path(__file__).resolve().parents[1]
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    assert list(README_BLOCK.finditer(pages[0].read_text())), "the README shows results through report blocks"
    for page in pages:
        for block in README_BLOCK.finditer(page.read_text()):  # DIR is relative to the page, as --readme reads it
            results = json.loads((page.parent / block["dir"] / "results.json").read_text())
            assert block["body"] == readme_block(results), (
                f"{page.name} block {block['dir']}: run `fedora report ... --readme {page.relative_to(root)}`"
            )


@pytest.mark.slow
def test_an_experiment_can_run_its_cells_through_flower(tmp_path):
    env = {**os.environ, "FEDORA_DATA_DIR": str(tmp_path / "data")}
    file = write(
        tmp_path / "flower.yaml",
        TINY.replace("name: tiny", "name: through-flower")
        .replace(
            "client_mix: {expert: 1, degraded: 1}}", "client_mix: {expert: 1, degraded: 1}, engine: flower, rounds: 1}"
        )
        .replace("[fedora-rc, td3bc-rb, individual, cql, iql], seed: [0, 1]", "[fedora], seed: [3]"),
    )
    done = fedora("experiment", str(file), "--out", str(tmp_path / "out"), env=env)
    assert done.returncode == 0, done.stderr
    run_dir = tmp_path / "out" / "runs" / "fedora__seed3"
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "finished"
    assert (run_dir / "logs" / "flower.log").stat().st_size > 0  # Flower's simulation ran it


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--set", "engine=flower"], "has engine flower; a grid on Ray trains on the batched engine"),
        (["--set", "engine=batched", "--processes"], "--ray and --processes"),
    ],
)
def test_a_grid_on_ray_refuses_flowers_engine_before_it_connects(tmp_path, capsys, extra, named):
    file = write(tmp_path / "tiny.yaml", TINY.replace("[fedora-rc, td3bc-rb, individual, cql, iql]", "[fedora]"))
    arguments = ["experiment", str(file), "--out", str(tmp_path / "out"), "--ray", "127.0.0.1:9", *extra]
    assert main(arguments) == 2  # 127.0.0.1:9 (discard) answers no Ray: the refusal came first
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and named in error, error
    assert not (tmp_path / "out" / "runs").exists()
