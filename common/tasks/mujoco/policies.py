"""The committed MuJoCo behaviour policies (``behaviours/<env>/<level>.pt`` + ``.json``) and their references.

Levels follow D4RL: ``random`` (uniform actions), ``medium`` (a checkpoint at about a third of the expert's
return), ``expert`` (the trained policy), ``medium-replay`` (the training replay buffer up to the medium
checkpoint). A committed actor is a plain ReLU MLP with a tanh output (TD3's deterministic actor), saved as
a torch payload that needs nothing but torch to run (:mod:`common.tasks.actors`); its manifest records the
command, seed, steps, library versions and the return measured on fresh episodes.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from common.data.provenance import SIMULATOR_PACKAGES, simulator_versions
from common.data.transitions import DatasetError
from common.tasks.actors import (  # noqa: F401 (ACTOR_FORMAT, build_actor_mlp: re-exported)
    ACTOR_FORMAT,
    action_bounds,
    actor_from_payload,
    build_actor_mlp,
)
from common.tasks.base import normalized_score as base_normalized_score

LEVELS = ("random", "medium", "medium-replay", "expert")
ENV_FAMILIES = {"Hopper-v5": "hopper", "HalfCheetah-v5": "halfcheetah", "Walker2d-v5": "walker2d"}
# D4RL's published reference returns (random, expert) for its v2 MuJoCo datasets (d4rl/infos.py).
D4RL_REFERENCE_RETURNS = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
}
BEHAVIOURS_DIR = Path(__file__).resolve().parent / "behaviours"  # package data: found in an installed copy too


def resolve_env_id(env_id: str) -> str:
    """``Hopper-v5``, ``hopper`` or a D4RL name like ``hopper-medium-v2`` -> ``Hopper-v5``."""
    if env_id in ENV_FAMILIES:
        return env_id
    family = env_id.lower().split("-")[0].split("/")[-1]
    for resolved, known in ENV_FAMILIES.items():
        if family == known:
            return resolved
    raise DatasetError(f"env_id: unknown environment '{env_id}' (expected one of {', '.join(ENV_FAMILIES)})")


def check_level(level: str) -> str:
    if level not in LEVELS:
        raise DatasetError(f"level: unknown level '{level}' (expected one of {', '.join(LEVELS)})")
    return level


def committed_file(env_id: str, level: str, suffix: str, behaviours_dir: str | Path | None = None) -> Path:
    """``behaviours/<env>/<level><suffix>``, or an error saying how to make it."""
    path = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id / f"{level}{suffix}"
    if not path.is_file():
        what = "manifest" if suffix == ".json" else "policy"
        raise DatasetError(
            f"{path}: no behaviour {what} for {env_id} {level} (train with `fedora data "
            f"train-behaviour {env_id}`, then `fedora data export-behaviour`)"
        )
    return path


def load_behaviour_manifest(env_id: str, level: str, behaviours_dir: str | Path | None = None) -> dict:
    env_id, level = resolve_env_id(env_id), check_level(level)
    path = committed_file(env_id, level, ".json", behaviours_dir)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None


def load_behaviour_policy(
    env_id: str, level: str, behaviours_dir: str | Path | None = None, seed: int = 0
) -> Callable[[np.ndarray], np.ndarray]:
    """``obs batch [B, obs_dim] -> action batch [B, act_dim]``. ``random`` samples uniform actions from a
    generator seeded with ``seed``; ``medium`` / ``expert`` run the committed actor MLP (torch only, no SB3)."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    if level == "medium-replay":
        raise DatasetError(f"level: '{level}' is a replay buffer, not a policy; it has no behaviour policy to load")
    if level == "random":
        env = gym.make(env_id)  # only the action bounds are needed
        low, high = (bound.astype(np.float32) for bound in action_bounds(env.action_space))
        env.close()
        rng = np.random.default_rng(seed)
        return lambda observations: rng.uniform(low, high, size=(len(observations), len(low))).astype(np.float32)
    path = committed_file(env_id, level, ".pt", behaviours_dir)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        return actor_from_payload(payload)
    except Exception as error:  # a truncated or foreign file: one clear error
        raise DatasetError(f"{path}: not a readable behaviour actor ({type(error).__name__}: {error})") from None


def reference_returns(
    env_id: str, reference: str = "v5", behaviours_dir: str | Path | None = None
) -> tuple[float, float]:
    """(R_random, R_expert). ``d4rl``: D4RL's published v2 references; ``v5``: measured here, read from the
    ``random.json`` / ``expert.json`` behaviour manifests, refused when measured with other simulator versions."""
    env_id = resolve_env_id(env_id)
    if reference == "d4rl":
        return D4RL_REFERENCE_RETURNS[ENV_FAMILIES[env_id]]
    if reference != "v5":
        raise DatasetError(f"reference: unknown reference '{reference}' (expected 'v5' or 'd4rl')")
    returns = []
    for level in ("random", "expert"):
        manifest = load_behaviour_manifest(env_id, level, behaviours_dir)
        measured = {name: (manifest.get("measured_with") or {}).get(name) for name in SIMULATOR_PACKAGES}
        if measured != simulator_versions():
            raise DatasetError(
                f"{committed_file(env_id, level, '.json', behaviours_dir)}: measured with {measured}, but this is "
                f"{simulator_versions()}; install the pinned versions or re-measure (`fedora data export-behaviour`)"
            )
        returns.append(float(manifest["return_mean"]))
    return returns[0], returns[1]


def normalized_score(
    env_id: str, episode_return: Any, reference: str = "v5", behaviours_dir: str | Path | None = None
) -> Any:
    """:func:`common.tasks.base.normalized_score` against the committed (``v5``) or D4RL's references."""
    return base_normalized_score(episode_return, reference_returns(env_id, reference, behaviours_dir))


def committed_levels(env_id: str, behaviours_dir: str | Path | None = None) -> list[dict]:
    """Each committed level's manifest, in :data:`LEVELS` order, with ``normalized``: its measured return's
    normalized score against D4RL's and the measured v5 references (None where v5 has no expert yet)."""
    env_id = resolve_env_id(env_id)
    directory = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id
    try:
        v5 = reference_returns(env_id, "v5", behaviours_dir)
    except DatasetError:
        v5 = None
    levels = []
    for level in LEVELS:
        if not (directory / f"{level}.json").is_file():
            continue
        manifest = load_behaviour_manifest(env_id, level, behaviours_dir)
        value = manifest.get("return_mean")
        references = {"d4rl": D4RL_REFERENCE_RETURNS[ENV_FAMILIES[env_id]], "v5": v5}
        manifest["normalized"] = {
            name: None if refs is None or value is None else float(base_normalized_score(value, refs))
            for name, refs in references.items()
        }
        levels.append(manifest)
    return levels
