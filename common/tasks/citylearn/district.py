"""The CityLearn district's constants and its gymnasium registration, without importing CityLearn.

The environment itself is :mod:`.env`; gymnasium imports it from the registry entry when one is made.
"""

from __future__ import annotations

from pathlib import Path

import gymnasium

ENV_ID = "fedora/CityLearn-v0"
DATASET_DIR = Path(__file__).resolve().parent / "data" / "citylearn_challenge_2020_climate_zone_1"
EPISODE_HOURS = 168
YEAR_HOURS = 8760
WEEKS = YEAR_HOURS // EPISODE_HOURS  # 52 whole weeks; the year's last day is never an episode's

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="common.tasks.citylearn.env:CityLearnDistrictEnv")
