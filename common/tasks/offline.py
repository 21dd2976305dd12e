"""``task: offline``: a federation over datasets of the user's own, in spaces of their own, with no simulator.

The spaces come from the data and the config, not from an environment: the observation width, and one
(low, high) bound per action dimension. There is no behaviour policy and nothing to build. Online
evaluation is optional: an environment named by a gymnasium id or a ``module:Class`` entry point; without
one the policy is trained and exported but never run, and a normalized score is given only where the
config names (random, expert) reference returns.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from common.algorithm.learner import ModelSpec
from common.tasks.base import Task, TaskError

OFFLINE = "offline"
NO_REFERENCES = (math.nan, math.nan)


@dataclass(frozen=True)
class OfflineTask(Task):
    """One run's offline task: its spaces and, optionally, where to evaluate the policy online."""

    obs_dim: int = 0
    action_low: tuple[float, ...] = ()
    action_high: tuple[float, ...] = ()
    eval_env: str = ""
    eval_env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    references: tuple[float, ...] = ()

    @classmethod
    def of(
        cls,
        obs_dim: int,
        action_low: tuple[float, ...],
        action_high: tuple[float, ...],
        eval_env: str = "",
        eval_env_kwargs: Mapping[str, Any] | None = None,
        references: tuple[float, ...] = (),
    ) -> OfflineTask:
        return cls(
            OFFLINE,
            eval_env,
            (),
            expert_level="",
            random_level="",
            obs_dim=obs_dim,
            action_low=action_low,
            action_high=action_high,
            eval_env=eval_env,
            eval_env_kwargs=dict(eval_env_kwargs or {}),
            references=references,
        )

    @property
    def evaluates_online(self) -> bool:
        return bool(self.eval_env)

    def check_levels(self, levels: Mapping[str, int] | list[str], field: str = "client_mix") -> None:
        """The clients are the user's own: no behaviour levels to check."""

    def model_spec(self, hidden_sizes: tuple[int, ...]) -> ModelSpec:
        if self.obs_dim < 1:
            raise TaskError(
                "task 'offline': config field 'observation_dim' is not set (and no client file was read "
                "to learn it from)"
            )
        if not self.action_low:
            raise TaskError(
                "task 'offline': config fields 'action_low' / 'action_high' are not set (and no Minari "
                "dataset's action space was read to learn them from)"
            )
        return ModelSpec.bounded(self.obs_dim, self.action_low, self.action_high, tuple(hidden_sizes))

    def make_env(self) -> gym.Env:
        """The evaluation environment: ``eval_env`` as a gymnasium id, or ``module:Class`` as an entry point."""
        if not self.eval_env:
            raise TaskError("task 'offline' has no eval_env: the policy is not evaluated online")
        kwargs = dict(self.eval_env_kwargs)
        target: Any = self.eval_env
        if ":" in self.eval_env and "/" not in self.eval_env.split(":", 1)[1]:
            target = gym.envs.registration.EnvSpec(
                id=f"offline-eval-{self.eval_env.rsplit(':', 1)[1]}", entry_point=self.eval_env
            )
        try:
            return gym.make(target, **kwargs)
        except Exception as error:  # gymnasium raises many kinds for an unknown id or a bad entry point
            raise TaskError(
                f"config field 'eval_env' = {self.eval_env!r} (eval_env_kwargs {kwargs}): cannot make "
                f"the environment ({type(error).__name__}: {error})"
            ) from None

    def check_eval_env(self) -> None:
        """The evaluation environment's spaces are the run's: one line naming what differs."""
        env = self.make_env()
        obs_dim, action = int(np.prod(env.observation_space.shape or ())), env.action_space
        env.close()
        if obs_dim != self.obs_dim:
            raise TaskError(
                f"config field 'eval_env' = {self.eval_env!r}: observations have {obs_dim} dimensions, "
                f"the run's have {self.obs_dim}"
            )
        if int(np.prod(action.shape or ())) != len(self.action_low):
            raise TaskError(
                f"config field 'eval_env' = {self.eval_env!r}: actions have {int(np.prod(action.shape or ()))} "
                f"dimensions, the run's bounds {len(self.action_low)}"
            )

    def reference_returns(self, cache_dir: Path) -> tuple[float, float]:
        """The config's (random, expert) returns; none given: NaN, and no normalized score."""
        if len(self.references) == 2:
            return float(self.references[0]), float(self.references[1])
        return NO_REFERENCES

    def behaviour_returns(self, cache_dir: Path, levels: Iterable[str]) -> dict[str, float]:
        """The user's own data: no behaviour policy is known to measure."""
        return {}

    def data_provenance(self) -> dict:
        return {"task": OFFLINE, "eval_env": self.eval_env}
