"""The CityLearn task: the wrapped district, its reward, the behaviour levels, and a real tiny federation on it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import common.tasks.citylearn as citylearn_task
from common.data.transitions import DatasetError
from common.tasks import get_task
from common.tasks.citylearn import ACTION_DIM, BEHAVIOURS_DIR, CITYLEARN, TRAINED_LEVELS, load_manifest, week_returns
from common.tasks.citylearn.district import ENV_ID, EPISODE_HOURS, WEEKS
from fedora_tools.citylearn_behaviours import IDLE_RETURN, LEVEL_FRACTIONS, choose_levels

pytestmark = pytest.mark.xdist_group("test_citylearn")  # one pytest worker: its tests share the environment

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def env():
    environment = gym.make(ENV_ID)
    yield environment
    environment.close()


def run_week(env, policy, week: int) -> tuple[list[float], list[tuple[bool, bool]], list[np.ndarray]]:
    observation, info = env.reset(seed=0, options={"week": week})
    assert info["week"] == week
    rewards, flags, observations, done = [], [], [observation], False
    while not done:
        observation, reward, terminated, truncated, _ = env.step(policy(observation))
        rewards.append(reward)
        flags.append((terminated, truncated))
        observations.append(observation)
        done = terminated or truncated
    return rewards, flags, observations


def test_the_district_is_one_central_controller_of_sixteen_thermal_stores(env):
    assert env.observation_space.shape == (76,) and env.action_space.shape == (ACTION_DIM,)
    assert np.all(env.action_space.low == -1.0) and np.all(env.action_space.high == 1.0)
    names = env.unwrapped.action_names
    assert names.count("cooling_storage") == 9 and names.count("dhw_storage") == 7  # no batteries
    assert CITYLEARN.model_spec((8,)).action_dim == ACTION_DIM


def test_a_week_is_167_transitions_ending_truncated_and_idle_stores_save_nothing(env):
    rewards, flags, observations = run_week(env, lambda _: np.zeros(ACTION_DIM), week=30)
    assert len(rewards) == EPISODE_HOURS - 1
    assert flags[-1] == (False, True) and all(flags[i] == (False, False) for i in range(len(flags) - 1))
    assert rewards == [0.0] * len(rewards)  # the reward is the import saved against idle stores
    assert all(np.all((o >= 0) & (o <= 1)) for o in observations)


def test_the_reward_is_the_grid_import_saved_against_idle_stores(env):
    """Charging every store fully at once costs import (r < 0 that hour); random control loses over a week."""
    rewards, _, _ = run_week(env, lambda _: np.ones(ACTION_DIM), week=26)
    assert rewards[0] < 0
    random_week = week_returns(citylearn_task.level_policy("random", np.random.default_rng(3)), [26], seed=3)
    assert random_week.shape == (1,) and random_week[0] < 0


def charge_at_night(observations: np.ndarray) -> np.ndarray:
    """Charge every store in the hours before 8 (observation 2 is the scaled hour), draw on them after."""
    return np.where(observations[:, [2]] < 0.3, 0.3, -0.2) * np.ones(ACTION_DIM)


def test_a_reused_environment_gives_the_same_week_as_a_fresh_one(env):
    fresh = week_returns(charge_at_night, [26, 27])
    reused = [gym.make(ENV_ID), env]
    assert np.array_equal(week_returns(charge_at_night, [26, 27], envs=reused), fresh)
    assert np.array_equal(week_returns(charge_at_night, [26, 27], envs=reused), fresh)
    assert fresh[0] != fresh[1]
    reused[0].close()


def test_the_week_comes_from_the_reset_seed(env):
    weeks = [env.reset(seed=seed)[1]["week"] for seed in range(40)]
    assert weeks == [env.reset(seed=seed)[1]["week"] for seed in range(40)]
    assert len(set(weeks)) > 10 and all(0 <= week < WEEKS for week in weeks)


RETURNS = st.lists(st.floats(min_value=-5000, max_value=5000), min_size=1, max_size=40)


@settings(max_examples=200, deadline=None)
@given(RETURNS)
def test_levels_are_the_best_policy_and_the_checkpoints_nearest_75_and_25_percent_of_the_way_from_idle(returns):
    records = [{"step": 1500 * (i + 1), "return_mean": value} for i, value in enumerate(returns)]
    best = max(returns)
    if best <= IDLE_RETURN:
        with pytest.raises(ValueError, match="not above idle"):
            choose_levels(records)
        return
    chosen = choose_levels(records)
    assert chosen["expert"]["return_mean"] == best
    for level, fraction in LEVEL_FRACTIONS.items():
        assert chosen[level] in records
        distance = abs(chosen[level]["return_mean"] / best - fraction)
        assert all(distance <= abs(r / best - fraction) + 1e-12 for r in returns)


def test_committed_levels_are_at_the_papers_fractions_of_the_way_from_idle_to_the_best():
    """The data levels leave headroom: High and Low above idle stores, the expert clearly above both."""
    assert CITYLEARN.reference_returns(Path()) == (0.0, load_manifest("expert")["return_mean"])
    returns = {level: load_manifest(level)["return_mean"] for level in CITYLEARN.levels}
    assert returns["expert"] > returns["high"] > returns["low"] > returns["idle"] == 0.0 > returns["random"]
    normalized = {level: load_manifest(level)["normalized"] for level in CITYLEARN.levels}
    assert normalized["idle"] == 0.0 and normalized["expert"] == pytest.approx(100.0)
    assert 55 <= normalized["high"] <= 90 and 10 <= normalized["low"] <= 45
    for level in TRAINED_LEVELS:
        manifest = load_manifest(level)
        assert manifest["weeks"] == WEEKS and manifest["citylearn"] == citylearn_task.citylearn_version()
        policy = CITYLEARN.make_behaviour(level, np.random.default_rng(0))
        action = policy(np.full(76, 0.5, dtype=np.float32))
        assert action.shape == (ACTION_DIM,) and np.all(np.abs(action) <= 1.0)


def test_references_measured_with_another_citylearn_are_refused(monkeypatch):
    monkeypatch.setattr(citylearn_task, "citylearn_version", lambda: "0.0.1")
    with pytest.raises(DatasetError, match="measured with citylearn"):
        CITYLEARN.reference_returns(Path())


def test_the_data_key_names_citylearn_the_district_data_and_the_behaviour_files():
    key = get_task("citylearn").data_provenance()
    assert key["versions"]["citylearn"] == citylearn_task.citylearn_version()
    assert set(key["behaviours"]) == set(TRAINED_LEVELS) and key["district_data"]
    assert (BEHAVIOURS_DIR / "expert.pt").is_file()


@pytest.mark.slow
def test_a_tiny_citylearn_federation_runs_with_the_figures_every_task_writes(tmp_path):
    sets = [
        "rounds=2",
        "local_epochs=1",
        "transitions_per_client=200",
        "client_mix={high: 1, low: 1}",
        "hidden_sizes=32,32",
        "eval_episodes=1",
        "final_eval_episodes=1",
        "eval_every=1",
        "batch_size=64",
        "engine=batched",  # the task's data, evaluation and figures; Flower's path is the end-to-end tests'
        f"output_dir={tmp_path / 'runs'}",
        f"data_dir={tmp_path / 'data'}",
    ]
    process = subprocess.run(
        [
            sys.executable,
            "-m",
            "fedora_server.cli",
            "run",
            "configs/citylearn.yaml",
            *[a for item in sets for a in ("--set", item)],
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert process.returncode == 0, process.stdout[-4000:] + process.stderr[-4000:]
    (run_dir,) = sorted((tmp_path / "runs").glob("*"))
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rounds"] == 2 and np.isfinite(summary["final_normalized_score"])
    for name in ("config.yaml", "metrics.csv", "server_return.png", "client_weights.png", "policy.npz"):
        assert (run_dir / name).is_file(), name
    manifest = json.loads(next((tmp_path / "data").rglob("manifest.json")).read_text())
    assert manifest["provenance"]["versions"]["citylearn"] == citylearn_task.citylearn_version()
