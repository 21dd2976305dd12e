"""CityLearn's 2020 district as one gymnasium environment: a central controller of 9 buildings' thermal stores.

Registered as ``fedora/CityLearn-v0`` by the package, whose registry entry names this module: gymnasium
imports it, and with it CityLearn (about 4 s here), only when such an environment is made, so clients and
tasks that do not use it never pay for it.

- **Episode:** one week, 168 hourly time steps (167 transitions), starting at the beginning of one of the
  year's 52 whole weeks, drawn from the reset seed. It ends truncated, never terminated: the week is a time
  limit, the district goes on.
- **Action:** 16 values in [-1, 1], one per store (9 chilled-water tanks, 7 domestic-hot-water tanks),
  scaled to CityLearn's per-store bounds: the fraction of the store's capacity to charge (> 0) or
  discharge (< 0) this hour; 0 leaves the store idle. The batteries of the schema are switched off.
- **Observation:** CityLearn's 76 active central-agent observations (calendar, weather and its forecasts,
  carbon intensity, each building's loads, solar generation, indoor climate and storage states), each
  min-max scaled to [0, 1] with the bounds CityLearn derives from the year's data.
- **Reward:** the grid import saved this hour against idle stores, in kWh: r_t = I_t^idle - I_t, where
  I_t = sum over buildings of max(net electricity consumption, 0) (CityLearn's ``IndependentSACReward`` is
  -I_t) and I_t^idle is the same hour of the same week with every action 0. The idle import does not depend
  on the actions, so the optimal policy is CityLearn's; subtracting it keeps a week's return about control,
  not about that week's weather (raw weekly returns span -21 000 to -42 000 kWh, the control's effect a
  few thousand).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from citylearn.citylearn import CityLearnEnv
from gymnasium import spaces

from common.tasks.citylearn.district import DATASET_DIR, EPISODE_HOURS, WEEKS


def district_schema(dataset_dir: Path = DATASET_DIR) -> dict[str, Any]:
    """The committed schema as published, with one central agent and the batteries switched off."""
    schema = json.loads((dataset_dir / "schema.json").read_text())
    schema["root_directory"] = str(dataset_dir)
    schema["central_agent"] = True
    schema["actions"]["electrical_storage"]["active"] = False
    schema["observations"]["electrical_storage_soc"]["active"] = False
    return schema


def _grid_import(citylearn_reward: list[float]) -> float:
    """I_t from CityLearn's central-agent reward [-I_t]."""
    return -float(citylearn_reward[0])


class _IdleImports:
    """I_t^idle for each week, simulated once per process with every store idle."""

    def __init__(self) -> None:
        self._env: CityLearnEnv | None = None
        self._weeks: dict[int, np.ndarray] = {}

    def __call__(self, week: int, action_dim: int) -> np.ndarray:
        if week not in self._weeks:
            if self._env is None:
                self._env = _make_citylearn()
            start_citylearn_week(self._env, week)
            imports, done, idle = [], False, [[0.0] * action_dim]
            while not done:
                _, reward, terminated, truncated, _ = self._env.step(idle)
                imports.append(_grid_import(reward))
                done = terminated or truncated
            self._weeks[week] = np.asarray(imports)
        return self._weeks[week]


IDLE_IMPORTS = _IdleImports()


def _make_citylearn() -> CityLearnEnv:
    return CityLearnEnv(district_schema())


def start_citylearn_week(env: CityLearnEnv, week: int) -> list:
    """Reset a CityLearn environment to the first hour of ``week`` (0-based); its raw observations."""
    start = week * EPISODE_HOURS
    env.episode_time_steps = [(start, start + EPISODE_HOURS - 1)]
    observations, _ = env.reset()
    return observations


class CityLearnDistrictEnv(gymnasium.Env):
    """The wrapped district; see the module docstring for its spaces, episode and reward."""

    metadata = {"render_modes": []}

    def __init__(self) -> None:
        self._env = _make_citylearn()
        raw_observations, raw_actions = self._env.observation_space[0], self._env.action_space[0]
        self._low = raw_observations.low.astype(np.float64)
        self._span = np.maximum(raw_observations.high - raw_observations.low, 1e-6).astype(np.float64)
        self._action_bound = raw_actions.high.astype(np.float32)  # symmetric: low == -high
        self.observation_space = spaces.Box(0.0, 1.0, raw_observations.shape, np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, raw_actions.shape, np.float32)
        self.observation_names = list(self._env.observation_names[0])
        self.action_names = list(self._env.action_names[0])
        self._week, self._hour, self._idle = 0, 0, np.zeros(0)

    def _observe(self, raw: list) -> np.ndarray:
        scaled = (np.asarray(raw[0], dtype=np.float64) - self._low) / self._span
        return np.clip(scaled, 0.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._week = (
            int(self.np_random.integers(WEEKS)) if not options or "week" not in options else int(options["week"])
        )
        self._hour = 0
        self._idle = IDLE_IMPORTS(self._week, len(self._action_bound))
        return self._observe(start_citylearn_week(self._env, self._week)), {"week": self._week}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        scaled = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0) * self._action_bound
        raw, reward, terminated, truncated, _ = self._env.step([scaled.tolist()])
        saved = float(self._idle[self._hour]) - _grid_import(reward)
        self._hour += 1
        ended = bool(terminated or truncated)
        return self._observe(raw), saved, False, ended, {"week": self._week}
