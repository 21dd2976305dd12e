"""The paper's CityLearn task (appendix, Fig. 11): a central controller of a 9-building district's thermal stores.

:mod:`.env` is the environment (``fedora/CityLearn-v0``: episodes, spaces and reward; imported, with
CityLearn, only when one is made). The behaviour levels
follow the paper's NeoRL data, "collected by a SAC policy trained to 75 % and 25 % of the best performance":
``high`` and ``low`` are SAC checkpoints acting as SAC acted while it trained (sampling its tanh-Gaussian
policy), chosen so that, so acting, they reach about 75 % and 25 % of the way from ``random`` (uniform
actions, normalized score 0) to ``expert``, the best deterministic policy SAC reached (score 100). They are
committed under ``behaviours/`` with manifests (made by ``fedora data train-behaviour citylearn``); their
returns and the references are means over the year's 52 weeks, one episode each.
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
from common.tasks.actors import ExploringActor, actor_from_payload
from common.tasks.base import BehaviourPolicy, Task
from common.tasks.citylearn.district import DATASET_DIR, ENV_ID, WEEKS

CITYLEARN_LEVELS = ("expert", "high", "low", "random")
TRAINED_LEVELS = ("expert", "high", "low")
BEHAVIOURS_DIR = Path(__file__).resolve().parent / "behaviours"
SAMPLED_LEVELS = ("high", "low")  # act by sampling SAC's policy; expert acts deterministically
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


def sampling_policy(
    payload: dict, rng: np.random.Generator, path: Path | str = "payload"
) -> Callable[[np.ndarray], np.ndarray]:
    """obs batch -> actions sampled from the snapshot's tanh-Gaussian policy, noise drawn from ``rng``."""
    actor = ExploringActor(payload, Path(path))
    return lambda observations: np.stack([actor(o, rng.standard_normal(ACTION_DIM)) for o in observations])


def level_policy(
    level: str, rng: np.random.Generator, behaviours_dir: Path = BEHAVIOURS_DIR
) -> Callable[[np.ndarray], np.ndarray]:
    """obs batch -> action batch of a level as it collects data (see the module docstring)."""
    if level == "random":
        return lambda observations: rng.uniform(-1.0, 1.0, (len(observations), ACTION_DIM)).astype(np.float32)
    payload = load_payload(level, behaviours_dir)
    if level in SAMPLED_LEVELS:
        return sampling_policy(payload, rng, behaviours_dir / f"{level}.pt")
    return actor_from_payload(payload)


class CityLearnBehaviour:
    """A level's policy on one observation."""

    def __init__(self, level: str, rng: np.random.Generator, behaviours_dir: Path = BEHAVIOURS_DIR) -> None:
        self._act = level_policy(level, rng, behaviours_dir)

    def reset(self) -> None:
        """Stateless; present for the behaviour-policy interface."""

    def __call__(self, observation: np.ndarray) -> np.ndarray:
        return np.asarray(self._act(np.asarray(observation, dtype=np.float32)[None])[0], dtype=np.float32)


def week_returns(
    act: Callable[[np.ndarray], np.ndarray] | None,
    weeks: list[int] | range = range(WEEKS),
    seed: int = 0,
    envs: list[gym.Env] | None = None,
) -> np.ndarray:
    """Each week's return under ``act`` (obs batch -> action batch; None: uniform random actions seeded with
    ``seed``), the weeks stepped side by side so an actor runs on batches; ``envs`` (one per week, reused
    across calls) saves building them."""
    own = envs is None
    if envs is None:
        envs = [gym.make(ENV_ID) for _ in weeks]
    observations = np.stack([env.reset(seed=seed, options={"week": week})[0] for env, week in zip(envs, weeks)])
    rng = np.random.default_rng(seed)
    returns, done = np.zeros(len(envs)), False
    while not done:
        actions = rng.uniform(-1.0, 1.0, (len(envs), ACTION_DIM)) if act is None else act(observations)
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
        """(random, expert) from the committed manifests, refused when measured with another CityLearn."""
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


CITYLEARN = CityLearnTask("citylearn", ENV_ID, CITYLEARN_LEVELS, expert_level="expert", random_level="random")
