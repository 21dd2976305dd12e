"""The CityLearn behaviour policies: SAC trained online, then its checkpoints at the paper's levels committed.

The paper's CityLearn data come from NeoRL, "collected by a SAC policy trained to 75 % and 25 % of the best
performance level". Here: SAC (sbx-rl, JAX, the ``train`` extra) on ``fedora/CityLearn-v0`` for
``total_steps`` environment steps, its actor snapshotted and its deterministic policy evaluated every
``eval_every`` steps on ``eval_weeks`` (a fixed spread of the year's weeks, to follow the training). Export
measures every snapshot on all 52 weeks, takes the best as ``expert`` and the ones nearest 75 % and 25 % of
the way from idle stores (return 0 by the reward's definition) to that best as ``high`` and ``low``, measures
``idle`` and ``random`` too, and writes ``<level>.pt`` + ``<level>.json`` into the task's ``behaviours/``.
Idle, not random, is the weak end: random charging loses about 2 000 kWh a week, and levels placed from it
fell below idle.

The run lives in ``.behaviour-runs/citylearn__sac__<seed>/`` (git-ignored): ``actors/step<N>.pt`` and
``evaluations.jsonl``, and export's ``year_evaluations.jsonl``. Training is short (about 25 minutes), so it
is not resumable: a fresh clone reruns it; export resumes its measurements.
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
from common.tasks.citylearn import BEHAVIOURS_DIR, citylearn_version, level_policy, week_returns
from common.tasks.citylearn.district import ENV_ID, WEEKS
from fedora_tools.behaviour_training import export_actor, library_versions

ALGORITHM = "SAC (sbx-rl)"
LEVEL_FRACTIONS = {"high": 0.75, "low": 0.25}  # of the way from idle stores to the best evaluation
IDLE_RETURN = 0.0  # the reward is the grid import saved against idle stores
LEVEL_ACTING = {"idle": "every store idle (action 0)", "random": "uniform random actions in [-1, 1]"}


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
    eval_weeks: tuple[int, ...] = field(default_factory=lambda: tuple(range(2, WEEKS, 6)))  # 9 weeks, a season apart


def run_dir_for(seed: int, root: Path = Path(".behaviour-runs")) -> Path:
    return root / f"citylearn__sac__{seed}"


def snapshot_steps(config: CityLearnSACConfig) -> list[int]:
    """Every ``eval_every`` steps, and the last."""
    return sorted({*range(config.eval_every, config.total_steps + 1, config.eval_every), config.total_steps})


def train_sac(config: CityLearnSACConfig, run_dir: Path, progress: bool = True) -> Path:
    """Train SAC from scratch into ``run_dir`` (replacing an earlier run there): an actor snapshot at every
    :func:`snapshot_steps` step, each evaluated as a deterministic policy."""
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
    write_json(
        run_dir / "run.json",
        {
            "config": asdict(config),
            "algorithm": ALGORITHM,
            "started": time.time(),
            "command": " ".join(shlex.quote(a) for a in sys.argv),
            "versions": library_versions(),
        },
    )
    started = time.time()
    for step in snapshot_steps(config):
        if step > model.num_timesteps:
            model.learn(total_timesteps=step - model.num_timesteps, reset_num_timesteps=False)
        payload = export_actor(model, ENV_ID)
        write_with(run_dir / "actors" / f"step{step}.pt", lambda stream, p=payload: torch.save(p, stream))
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
                f"(idle {IDLE_RETURN:.0f}) | {time.time() - started:.0f} s",
                flush=True,
            )
    for environment in (env, *eval_envs):
        environment.close()
    return run_dir


def choose_levels(evaluations: list[dict]) -> dict[str, dict]:
    """{level: evaluation record}: the best as expert; for each of :data:`LEVEL_FRACTIONS` the record nearest
    that fraction of the way from idle stores to the best."""
    best = max(evaluations, key=lambda record: record["return_mean"])
    span = best["return_mean"] - IDLE_RETURN
    if span <= 0:
        raise ValueError(
            f"SAC's best evaluation ({best['return_mean']:.1f} kWh a week) is not above idle stores "
            f"({IDLE_RETURN:.0f}): no headroom to place levels in"
        )
    chosen = {"expert": best}
    for level, fraction in LEVEL_FRACTIONS.items():
        chosen[level] = min(evaluations, key=lambda r: abs((r["return_mean"] - IDLE_RETURN) / span - fraction))
    return chosen


def _snapshot(run_dir: Path, step: int) -> dict:
    return torch.load(run_dir / "actors" / f"step{step}.pt", map_location="cpu", weights_only=True)


def _read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line] if path.is_file() else []


def year_evaluations(run_dir: Path, progress: bool = True) -> list[dict]:
    """Every snapshot's deterministic policy on all 52 weeks, the record rewritten after each so an interrupted
    export resumes. The levels are chosen on these: the training's 9 weeks ranked snapshots that the year
    did not (its best on 9 weeks was below another snapshot on 52)."""
    path = run_dir / "year_evaluations.jsonl"
    records = {record["step"]: record for record in _read_jsonl(path)}
    steps = sorted(int(snapshot.stem[4:]) for snapshot in (run_dir / "actors").glob("step*.pt"))
    envs = [gym.make(ENV_ID) for _ in range(WEEKS)] if set(steps) - set(records) else []
    for step in steps:
        if step in records:
            continue
        returns = week_returns(actor_from_payload(_snapshot(run_dir, step)), envs=envs)
        records[step] = {"step": step, "return_mean": float(returns.mean()), "return_std": float(returns.std())}
        text = "".join(json.dumps(records[s]) + "\n" for s in sorted(records))
        write_with(path, lambda stream, t=text: stream.write(t.encode()))
        if progress:
            print(f"step {step:>7}: {records[step]['return_mean']:8.1f} kWh a week over the year", flush=True)
    for env in envs:
        env.close()
    return [records[step] for step in steps]


def export_levels(run_dir: Path, behaviours_dir: Path = BEHAVIOURS_DIR, progress: bool = True) -> list[Path]:
    """Measure every snapshot, idle and random on all 52 weeks, choose the levels, write their actors and
    manifests."""
    run_dir, behaviours_dir = Path(run_dir), Path(behaviours_dir)
    run = json.loads((run_dir / "run.json").read_text())
    seed = run["config"]["seed"]
    training_returns = {r["step"]: r["return_mean"] for r in _read_jsonl(run_dir / "evaluations.jsonl")}
    chosen = choose_levels(year_evaluations(run_dir, progress))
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
    measured: dict[str, tuple[float, float, str]] = {}  # level: (mean, std over the weeks, how it acts)
    for level in ("idle", "random"):
        returns = week_returns(level_policy(level, np.random.default_rng(seed)), seed=seed)
        measured[level] = (float(returns.mean()), float(returns.std()), LEVEL_ACTING[level])
    for level, record in chosen.items():
        payload = _snapshot(run_dir, record["step"])
        write_with(behaviours_dir / f"{level}.pt", lambda stream, p=payload: torch.save(p, stream))
        measured[level] = (record["return_mean"], record["return_std"], "deterministic (SAC's mean action)")
    idle_mean, best_mean = measured["idle"][0], measured["expert"][0]
    written = []
    for level, (mean, std, acting) in measured.items():
        manifest = {
            "level": level,
            **common,
            "acting": acting,
            "return_mean": mean,
            "return_std": std,
            "weeks": WEEKS,
            "normalized": 100.0 * (mean - idle_mean) / (best_mean - idle_mean),
        }
        if level in chosen:
            manifest |= {
                "env_steps": chosen[level]["step"],
                "training_eval_return": training_returns.get(chosen[level]["step"]),
                "target_fraction_of_best": LEVEL_FRACTIONS.get(level, 1.0),
            }
        write_json(behaviours_dir / f"{level}.json", manifest)
        written.append(behaviours_dir / f"{level}.json")
    record_dir = behaviours_dir / "training"  # the run's record, committed beside the levels it chose
    record_dir.mkdir(exist_ok=True)
    for name in ("run.json", "evaluations.jsonl", "year_evaluations.jsonl"):
        write_with(record_dir / name, lambda stream, n=name: stream.write((run_dir / n).read_bytes()))
    (record_dir / "sampled_evaluations.jsonl").unlink(missing_ok=True)
    return written
