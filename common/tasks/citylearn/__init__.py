"""The paper's CityLearn task (appendix, Fig. 11): a central controller of a 9-building district's thermal stores.

:mod:`.env` is the environment (``fedora/CityLearn-v0``: episodes, spaces and reward; imported, with
CityLearn, only when one is made). The behaviour levels follow the paper's NeoRL data, "collected by a SAC
policy trained to 75 % and 25 % of the best performance", placed on the return between ``idle`` (every store
left idle, normalized score 0) and ``expert`` (the best deterministic policy SAC reached, score 100): ``high``
and ``low`` are the SAC checkpoints nearest 75 % and 25 % of that way. Idle is the weak end because doing
nothing is what a controller must beat: uniform random charging (``random``) loses about 2 000 kWh a week, so
levels placed from random put both data levels below idle, and every method learnt to leave the stores idle.
Every trained level acts deterministically (SAC's mean action), as it collects data. They are committed under
``behaviours/`` with manifests (made by ``fedora data train-behaviour citylearn``); their returns and the
references are means over the year's 52 weeks, one episode each.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from common.data.provenance import file_sha256, files_sha256
from common.data.transitions import DatasetError
from common.tasks.actors import actor_from_payload
from common.tasks.base import BehaviourPolicy, Task
from common.tasks.citylearn.district import DATASET_DIR, ENV_ID, WEEKS

CITYLEARN_LEVELS = ("expert", "high", "low", "idle", "random")
TRAINED_LEVELS = ("expert", "high", "low")
BEHAVIOURS_DIR = Path(__file__).resolve().parent / "behaviours"
ACTION_DIM = 16  # 9 chilled-water + 7 domestic-hot-water stores (checked against the environment in the tests)


def citylearn_version() -> str | None:
    try:
        return metadata.version("citylearn")
    except metadata.PackageNotFoundError:
        return None


def manifest_path(level: str, behaviours_dir: Path = BEHAVIOURS_DIR) -> Path:
    path = behaviours_dir / f"{level}.json"
    if not path.is_file():
        raise DatasetError(
            f"{path}: no CityLearn behaviour manifest for level {level!r} "
            "(make them with `fedora data train-behaviour citylearn`)"
        )
    return path


def load_manifest(level: str, behaviours_dir: Path = BEHAVIOURS_DIR) -> dict:
    path = manifest_path(level, behaviours_dir)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None


def load_payload(level: str, behaviours_dir: Path = BEHAVIOURS_DIR) -> dict:
    path = behaviours_dir / f"{level}.pt"
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        actor_from_payload(payload)  # a payload that does not make an actor is refused here, in one line
        return payload
    except FileNotFoundError:
        raise DatasetError(
            f"{path}: no CityLearn behaviour policy for level {level!r} "
            "(make them with `fedora data train-behaviour citylearn`)"
        ) from None
    except Exception as error:  # a truncated or foreign file: one clear error
        raise DatasetError(f"{path}: not a readable behaviour actor ({type(error).__name__}: {error})") from None


def level_policy(
    level: str, rng: np.random.Generator, behaviours_dir: Path = BEHAVIOURS_DIR
) -> Callable[[np.ndarray], np.ndarray]:
    """obs batch -> action batch of a level as it collects data (see the module docstring)."""
    if level == "random":
        return lambda observations: rng.uniform(-1.0, 1.0, (len(observations), ACTION_DIM)).astype(np.float32)
    if level == "idle":
        return lambda observations: np.zeros((len(observations), ACTION_DIM), dtype=np.float32)
    return actor_from_payload(load_payload(level, behaviours_dir))


class CityLearnBehaviour:
    """A level's policy on one observation."""

    def __init__(self, level: str, rng: np.random.Generator, behaviours_dir: Path = BEHAVIOURS_DIR) -> None:
        self._act = level_policy(level, rng, behaviours_dir)

    def reset(self) -> None:
        """Stateless; present for the behaviour-policy interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(np.asarray(observation, dtype=np.float32)[None])[0], dtype=np.float32)


def week_returns(
    act: Callable[[np.ndarray], np.ndarray],
    weeks: list[int] | range = range(WEEKS),
    seed: int = 0,
    envs: list[gym.Env] | None = None,
) -> np.ndarray:
    """Each week's return under ``act`` (obs batch -> action batch, e.g. :func:`level_policy`), reset with
    ``seed``, the weeks stepped side by side so an actor runs on batches; ``envs`` (one per week, reused
    across calls) saves building them."""
    own = envs is None
    if envs is None:
        envs = [gym.make(ENV_ID) for _ in weeks]
    observations = np.stack([env.reset(seed=seed, options={"week": week})[0] for env, week in zip(envs, weeks)])
    returns, done = np.zeros(len(envs)), False
    while not done:
        actions = act(observations)
        steps = [env.step(action) for env, action in zip(envs, actions)]
        observations = np.stack([step[0] for step in steps])
        returns += [float(step[1]) for step in steps]
        done = all(step[3] for step in steps)  # every week has the same length
    if own:
        for env in envs:
            env.close()
    return returns


@dataclass(frozen=True)
class CityLearnTask(Task):
    def make_behaviour(self, level: str, rng: np.random.Generator) -> BehaviourPolicy:
        self.check_levels([level], field="level")
        return CityLearnBehaviour(level, rng)

    def data_provenance(self) -> dict:
        """The environment and behaviour code, the committed district data, the committed behaviour actors
        and the simulator versions, CityLearn's among them."""
        provenance = super().data_provenance()
        provenance["district_data"] = files_sha256(sorted(DATASET_DIR.iterdir()))
        provenance["behaviours"] = {
            level: file_sha256(BEHAVIOURS_DIR / f"{level}.pt")
            for level in TRAINED_LEVELS
            if (BEHAVIOURS_DIR / f"{level}.pt").is_file()
        }
        provenance["versions"] = {**provenance["versions"], "citylearn": citylearn_version()}
        return provenance

    def reference_returns(self, cache_dir: Path) -> tuple[float, float]:
        """(idle, expert) from the committed manifests, refused when measured with another CityLearn."""
        returns = []
        for level in (self.random_level, self.expert_level):
            manifest = load_manifest(level)
            if manifest.get("citylearn") != citylearn_version():
                raise DatasetError(
                    f"{manifest_path(level)}: measured with citylearn {manifest.get('citylearn')}, "
                    f"but this is {citylearn_version()}; install the pinned version"
                )
            returns.append(float(manifest["return_mean"]))
        return returns[0], returns[1]

    def behaviour_returns(self, cache_dir: Path, levels: Iterable[str]) -> dict[str, float]:
        """Each level's return as its committed manifest records it."""
        return {level: float(load_manifest(level)["return_mean"]) for level in dict.fromkeys(levels)}


CITYLEARN = CityLearnTask("citylearn", ENV_ID, CITYLEARN_LEVELS, expert_level="expert", random_level="idle")
