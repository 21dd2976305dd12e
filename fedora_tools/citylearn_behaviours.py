"""The CityLearn behaviour policies: SAC trained online, then its checkpoints at the paper's levels committed.

The paper's CityLearn data come from NeoRL, "collected by a SAC policy trained to 75 % and 25 % of the best
performance level". Here: SAC (sbx-rl, JAX, the ``train`` extra) on ``fedora/CityLearn-v0`` for
``total_steps`` environment steps, its actor snapshotted (densely early on, :attr:`CityLearnSACConfig.snapshot_phases`,
every ``eval_every`` after) and its deterministic policy evaluated every ``eval_every`` steps on ``eval_weeks``
(a fixed spread of the year's weeks). Export takes the best snapshot as
``expert``, evaluates every snapshot again acting as SAC acted (sampling), takes the ones nearest 75 % and
25 % of the way from uniform random actions to that best as ``high`` and ``low``, measures each level (and
``random``) on all 52 weeks, and writes ``<level>.pt`` + ``<level>.json`` into the task's ``behaviours/``.
Sampling is what spans the levels here: an untrained actor's mean action is about 0, idle stores, which is
already far better than random actions.

The run lives in ``.behaviour-runs/citylearn__sac__<seed>/`` (git-ignored): ``actors/step<N>.pt`` and
``evaluations.jsonl``. It is short (minutes), so it is not resumable: a fresh clone reruns it.
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from common.files import write_json, write_with
from common.tasks.actors import actor_from_payload
from common.tasks.citylearn import BEHAVIOURS_DIR, SAMPLED_LEVELS, citylearn_version, sampling_policy, week_returns
from common.tasks.citylearn.district import ENV_ID, WEEKS
from fedora_tools.behaviour_training import export_actor, library_versions

ALGORITHM = "SAC (sbx-rl)"
LEVEL_FRACTIONS = {"high": 0.75, "low": 0.25}  # of the way from random to the best evaluation


@dataclass
class CityLearnSACConfig:
    seed: int = 0
    total_steps: int = 40_500  # about 240 weekly episodes
    learning_starts: int = 1_000
    batch_size: int = 256
    learning_rate: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    hidden_sizes: tuple[int, ...] = (256, 256)
    eval_every: int = 1_500
    # SAC's sampled return climbs from about uniform random's to 65 % of its final best within its first 100
    # updates and to 90 % within 200 (measured), so the low level lies there: snapshots every `every` steps
    # until `until`, phase by phase from the first update, then every eval_every
    snapshot_phases: tuple[tuple[int, int], ...] = ((10, 1_200), (100, 3_000))
    eval_weeks: tuple[int, ...] = field(default_factory=lambda: tuple(range(2, WEEKS, 6)))  # 9 weeks, a season apart


def run_dir_for(seed: int, root: Path = Path(".behaviour-runs")) -> Path:
    return root / f"citylearn__sac__{seed}"


def fine_until(config: CityLearnSACConfig) -> int:
    """The first step of the coarse snapshots (every ``eval_every``, each evaluated)."""
    return config.snapshot_phases[-1][1] if config.snapshot_phases else config.learning_starts


def snapshot_steps(config: CityLearnSACConfig) -> list[int]:
    """The steps of :attr:`~CityLearnSACConfig.snapshot_phases`, then every ``eval_every`` to ``total_steps``."""
    steps, start = {config.total_steps}, config.learning_starts
    for every, until in config.snapshot_phases:
        steps.update(range(start, until, every))
        start = until
    steps.update(range(fine_until(config), config.total_steps + 1, config.eval_every))
    return sorted(step for step in steps if step <= config.total_steps)


def train_sac(config: CityLearnSACConfig, run_dir: Path, progress: bool = True) -> Path:
    """Train SAC from scratch into ``run_dir`` (replacing an earlier run there): an actor snapshot at every
    :func:`snapshot_steps` step, the deterministic policy evaluated at the coarse ones."""
    from sbx import SAC  # the `train` extra

    torch.set_num_threads(1)
    run_dir = Path(run_dir)
    shutil.rmtree(run_dir / "actors", ignore_errors=True)
    (run_dir / "actors").mkdir(parents=True)
    (run_dir / "evaluations.jsonl").unlink(missing_ok=True)
    env = gym.make(ENV_ID)
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        buffer_size=config.total_steps,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        tau=config.tau,
        policy_kwargs={"net_arch": list(config.hidden_sizes)},
        seed=config.seed,
        verbose=0,
    )
    weeks = list(config.eval_weeks)
    eval_envs = [gym.make(ENV_ID) for _ in weeks]
    random_return = float(week_returns(None, weeks, seed=config.seed, envs=eval_envs).mean())
    write_json(
        run_dir / "run.json",
        {
            "config": asdict(config),
            "algorithm": ALGORITHM,
            "started": time.time(),
            "command": " ".join(shlex.quote(a) for a in sys.argv),
            "random_eval_return": random_return,
            "versions": library_versions(),
        },
    )
    started = time.time()
    for step in snapshot_steps(config):
        if step > model.num_timesteps:
            model.learn(total_timesteps=step - model.num_timesteps, reset_num_timesteps=False)
        payload = export_actor(model, ENV_ID)
        write_with(run_dir / "actors" / f"step{step}.pt", lambda stream, p=payload: torch.save(p, stream))
        if step < fine_until(config):
            continue
        returns = week_returns(actor_from_payload(payload), weeks, envs=eval_envs)
        record = {
            "step": step,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "weeks": weeks,
            "time": time.time(),
        }
        with open(run_dir / "evaluations.jsonl", "a") as stream:
            stream.write(json.dumps(record) + "\n")
        if progress:
            print(
                f"step {step:>7}/{config.total_steps}: saved {record['return_mean']:8.1f} kWh a week "
                f"(random {random_return:.1f}) | {time.time() - started:.0f} s",
                flush=True,
            )
    for environment in (env, *eval_envs):
        environment.close()
    return run_dir


def choose_levels(deterministic: list[dict], sampled: list[dict], random_return: float) -> dict[str, dict]:
    """{level: evaluation record}: the best deterministic record as expert; for each of :data:`LEVEL_FRACTIONS`
    the sampled record nearest that fraction of the way from random to the best."""
    best = max(deterministic, key=lambda record: record["return_mean"])
    span = best["return_mean"] - random_return
    if span <= 0:
        raise ValueError(
            f"SAC's best evaluation ({best['return_mean']:.1f}) is not above random "
            f"({random_return:.1f}): nothing to choose levels from"
        )
    chosen = {"expert": best}
    for level, fraction in LEVEL_FRACTIONS.items():
        chosen[level] = min(sampled, key=lambda r: abs((r["return_mean"] - random_return) / span - fraction))
    return chosen


def _snapshot(run_dir: Path, step: int) -> dict:
    return torch.load(run_dir / "actors" / f"step{step}.pt", map_location="cpu", weights_only=True)


def sampled_evaluations(run_dir: Path, weeks: list[int], seed: int) -> list[dict]:
    """Every snapshot acting as SAC acted (sampling), on the training evaluation's weeks."""
    records, envs = [], [gym.make(ENV_ID) for _ in weeks]
    for step in sorted(int(path.stem[4:]) for path in (run_dir / "actors").glob("step*.pt")):
        policy = sampling_policy(_snapshot(run_dir, step), np.random.default_rng(seed + step))
        returns = week_returns(policy, weeks, envs=envs)
        records.append({"step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std())})
    for env in envs:
        env.close()
    return records


def export_levels(run_dir: Path, behaviours_dir: Path = BEHAVIOURS_DIR) -> list[Path]:
    """Choose the levels, measure them and random on all 52 weeks, write their actors and manifests."""
    run_dir, behaviours_dir = Path(run_dir), Path(behaviours_dir)
    run = json.loads((run_dir / "run.json").read_text())
    seed = run["config"]["seed"]
    deterministic = [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines() if line]
    sampled = sampled_evaluations(run_dir, list(run["config"]["eval_weeks"]), seed)
    write_with(
        run_dir / "sampled_evaluations.jsonl",
        lambda stream: stream.write("".join(json.dumps(record) + "\n" for record in sampled).encode()),
    )
    chosen = choose_levels(deterministic, sampled, run["random_eval_return"])
    behaviours_dir.mkdir(parents=True, exist_ok=True)
    common = {
        "env_id": ENV_ID,
        "algorithm": ALGORITHM,
        "citylearn": citylearn_version(),
        "training_command": run["command"],
        "training_config": run["config"],
        "versions": library_versions(),
        "measured_on": f"all {WEEKS} weeks of the year, one episode each",
    }
    measured = {"random": (week_returns(None, seed=seed), "uniform random actions in [-1, 1]")}
    for level, record in chosen.items():
        payload = _snapshot(run_dir, record["step"])
        write_with(behaviours_dir / f"{level}.pt", lambda stream, p=payload: torch.save(p, stream))
        if level in SAMPLED_LEVELS:
            act, acting = sampling_policy(payload, np.random.default_rng(seed)), "sampling SAC's tanh-Gaussian policy"
        else:
            act, acting = actor_from_payload(payload), "deterministic (SAC's mean action)"
        measured[level] = (week_returns(act), acting)
    random_mean, best_mean = float(measured["random"][0].mean()), float(measured["expert"][0].mean())
    written = []
    for level, (returns, acting) in measured.items():
        manifest = {
            "level": level,
            **common,
            "acting": acting,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "weeks": WEEKS,
            "normalized": 100.0 * (float(returns.mean()) - random_mean) / (best_mean - random_mean),
        }
        if level in chosen:
            manifest |= {
                "env_steps": chosen[level]["step"],
                "training_eval_return": chosen[level]["return_mean"],
                "target_fraction_of_best": LEVEL_FRACTIONS.get(level, 1.0),
            }
        write_json(behaviours_dir / f"{level}.json", manifest)
        written.append(behaviours_dir / f"{level}.json")
    return written
