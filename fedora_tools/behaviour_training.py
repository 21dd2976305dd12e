"""Online training of the behaviour policies that generate the offline datasets (D4RL's recipe, on MuJoCo v5).

D4RL's levels: ``expert`` is the fully trained policy, ``medium`` a checkpoint reaching about one third of
the expert's return, ``medium-replay`` the replay buffer up to the medium checkpoint, ``random`` uniform
actions. We train TD3 (stable-baselines3) and keep, in a run directory that survives interruption:

    state.json              latest checkpoint step, medium step, config (written last: the commit point)
    model_step<N>.zip       SB3 model + optimisers at step N
    buffer_step<N>.npz      filled part of the replay buffer at step N
    actors/step<N>.pt       plain-MLP export of the actor at every evaluation (see :func:`export_actor`)
    evaluations.jsonl       one line per evaluation: step, return mean/std over ``eval_episodes`` episodes
    medium_replay.npz       compressed replay buffer at the medium checkpoint (D4RL's medium-replay)

Reproduction tooling, apart from the library a client imports at run time: the committed actors'
format and loader live in :mod:`common.tasks.mujoco.policies`. ``stable_baselines3`` (the ``train``
extra) is imported only inside :func:`train_behaviour`.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from common.files import write_json, write_with
from common.tasks.base import episode_outcomes
from common.tasks.mujoco import HALFCHEETAH, HOPPER, WALKER2D
from common.tasks.mujoco.levels import BEHAVIOUR_RUNS_DIR
from common.tasks.mujoco.policies import (
    ACTOR_FORMAT,
    actor_from_payload,
    build_actor_mlp,
    load_behaviour_policy,
)

TASKS_BY_ENV = {task.env_id: task for task in (HOPPER, HALFCHEETAH, WALKER2D)}
SUPPORTED_ENVS = tuple(TASKS_BY_ENV)
# Returns a trained policy must reach to be committed as ``expert`` (mean of >= 10 episodes).
EXPERT_RETURN_TARGETS = {"Hopper-v5": 3000.0, "HalfCheetah-v5": 7000.0, "Walker2d-v5": 3500.0}
# Training picks snapshots on evaluation seed 10000; manifests report returns on fresh episodes (no winner's curse).
EXPORT_EVAL_SEED = 20_000
DEFAULT_RUNS_DIR = BEHAVIOUR_RUNS_DIR


@dataclass
class BehaviourTrainingConfig:
    # what to train
    env_id: str = "Hopper-v5"
    seed: int = 0
    total_steps: int = 1_000_000  # environment steps; the replay buffer holds all of them (never wraps)
    # TD3 (hyper-parameters of Fujimoto et al. 2018 / rl-baselines3-zoo for MuJoCo)
    learning_rate: float = 3e-4
    batch_size: int = 100  # as in the TD3 paper; 2.5x cheaper per step than 256 on one CPU thread
    learning_starts: int = 10_000  # uniform random actions before the first update
    exploration_noise: float = 0.1  # std of Gaussian action noise
    hidden_sizes: tuple[int, ...] = (256, 256)
    # bookkeeping
    checkpoint_every: int = 10_000  # env steps between full (model + buffer) checkpoints
    eval_every: int = 10_000  # env steps between evaluations (and actor snapshots)
    eval_episodes: int = 10
    medium_fraction: float = 1.0 / 3.0  # medium checkpoint: snapshot closest to fraction x expert target ...
    snapshot_every: int = 2_000  # ... among actor snapshots this often, searched once an evaluation crosses it
    torch_threads: int = 1


def set_seed(seed: int) -> None:
    np.random.seed(seed)
    torch.manual_seed(seed)


def export_actor(model, env_id: str) -> dict:
    """A plain-torch payload of the SB3 TD3 actor: ``torch.load`` + :func:`build_actor_mlp` restore it."""
    mu = model.policy.actor.mu  # nn.Sequential(Linear, ReLU, ..., Linear, Tanh)
    linears = [m for m in mu if isinstance(m, nn.Linear)]
    hidden = [m.out_features for m in linears[:-1]]
    plain = build_actor_mlp(linears[0].in_features, linears[-1].out_features, hidden)
    plain.load_state_dict({k: v.detach().cpu().clone() for k, v in mu.state_dict().items()})
    space = model.action_space
    return {
        "format": ACTOR_FORMAT,
        "env_id": env_id,
        "obs_dim": int(linears[0].in_features),
        "action_dim": int(linears[-1].out_features),
        "hidden_sizes": hidden,
        "action_low": np.asarray(space.low, dtype=np.float32).tolist(),
        "action_high": np.asarray(space.high, dtype=np.float32).tolist(),
        "state_dict": plain.state_dict(),
        "num_timesteps": int(model.num_timesteps),
    }


def evaluate_policy(
    act: Callable[[np.ndarray], np.ndarray] | None, env_id: str, episodes: int = 10, seed: int = 10_000
) -> np.ndarray:
    """Undiscounted return of ``episodes`` episodes (``act=None``: uniform random actions), stepped in
    lock-step so the actor runs on batches."""
    act = act or load_behaviour_policy(env_id, "random", seed=seed)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batches: extra threads only spin on a busy machine
    try:
        return episode_outcomes(TASKS_BY_ENV[env_id], lambda observations, _: act(observations), episodes, seed)[0]
    finally:
        torch.set_num_threads(threads)


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}
    for name in ("gymnasium", "mujoco", "stable_baselines3"):
        try:
            versions[name] = __import__(name).__version__
        except ImportError:
            pass
    return versions


# ----------------------------------------------------------------------------- replay buffer persistence

_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def buffer_arrays(buffer) -> dict[str, np.ndarray]:
    """The filled rows of an SB3 ReplayBuffer (single env; the buffer never wraps in our runs)."""
    size = buffer.buffer_size if buffer.full else buffer.pos
    return {name: getattr(buffer, name)[:size, 0].copy() for name in _BUFFER_FIELDS}


def save_buffer(buffer, path: Path, compressed: bool = False) -> None:
    arrays = buffer_arrays(buffer)
    saver = np.savez_compressed if compressed else np.savez
    write_with(path, lambda stream: saver(stream, **arrays))


def restore_buffer(buffer, path: Path) -> None:
    with np.load(path) as archive:
        size = len(archive["rewards"])
        for name in _BUFFER_FIELDS:
            getattr(buffer, name)[:size, 0] = archive[name]
    buffer.pos = size % buffer.buffer_size
    buffer.full = size >= buffer.buffer_size
    if size:
        # The interrupted episode ends here: mark it truncated (a boundary, not a terminal, for the TD target).
        last = (buffer.pos - 1) % buffer.buffer_size
        if not buffer.dones[last, 0]:
            buffer.dones[last, 0] = 1.0
            buffer.timeouts[last, 0] = 1.0


# ----------------------------------------------------------------------------- training


def read_state(run_dir: Path) -> dict | None:
    path = run_dir / "state.json"
    return json.loads(path.read_text()) if path.is_file() else None


def read_evaluations(run_dir: Path) -> list[dict]:
    path = run_dir / "evaluations.jsonl"
    if not path.is_file():
        return []
    latest: dict[int, dict] = {}  # after a resume a step may be evaluated again: the newest line wins
    for line in path.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            latest[record["step"]] = record
    return [latest[step] for step in sorted(latest)]


def train_behaviour(config: BehaviourTrainingConfig, run_dir: Path, progress: bool = True) -> Path:
    """Train (or resume) TD3 on ``config.env_id`` in ``run_dir``; return ``run_dir``. Safe to kill at any time:
    the next call resumes from the last committed checkpoint."""
    from stable_baselines3 import TD3  # the `train` extra, needed only here
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    if config.env_id not in SUPPORTED_ENVS:
        raise ValueError(f"env_id: unknown environment '{config.env_id}' (expected one of {', '.join(SUPPORTED_ENVS)})")
    torch.set_num_threads(config.torch_threads)
    run_dir = Path(run_dir)
    (run_dir / "actors").mkdir(parents=True, exist_ok=True)
    state = read_state(run_dir)
    command = " ".join(shlex.quote(a) for a in sys.argv)

    env = gym.make(config.env_id)
    action_dim = env.action_space.shape[0]
    if state is None:
        set_seed(config.seed)
        model = TD3(
            "MlpPolicy",
            env,
            learning_rate=config.learning_rate,
            buffer_size=config.total_steps,
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            action_noise=NormalActionNoise(np.zeros(action_dim), config.exploration_noise * np.ones(action_dim)),
            policy_kwargs={"net_arch": list(config.hidden_sizes)},
            seed=config.seed,
            device="cpu",
            verbose=0,
        )
        state = {
            "config": asdict(config),
            "command": command,
            "checkpoint_step": 0,
            "medium_step": None,
            "started": time.time(),
            "versions": library_versions(),
        }
    else:
        saved = BehaviourTrainingConfig(**{**state["config"], "hidden_sizes": tuple(state["config"]["hidden_sizes"])})
        if saved.env_id != config.env_id or saved.seed != config.seed:
            raise ValueError(
                f"{run_dir / 'state.json'}: run was for {saved.env_id} seed {saved.seed}, not "
                f"{config.env_id} seed {config.seed}; use another --run-dir"
            )
        # training hyper-parameters stay the run's; the budget may grow and the bookkeeping intervals may change
        config = BehaviourTrainingConfig(
            **{
                **asdict(saved),
                "total_steps": max(saved.total_steps, config.total_steps),
                "checkpoint_every": config.checkpoint_every,
                "eval_every": config.eval_every,
            }
        )
        step = state["checkpoint_step"]
        model = TD3.load(
            run_dir / f"model_step{step}.zip", env=env, device="cpu", custom_objects={"buffer_size": config.total_steps}
        )
        model.set_random_seed(config.seed + step)  # fresh but reproducible randomness after a resume
        restore_buffer(model.replay_buffer, run_dir / f"buffer_step{step}.npz")
        state.setdefault("resumed_at_steps", []).append(step)
        if state["medium_step"] is not None and state["medium_step"] > step:
            state["medium_step"] = None  # taken after the last checkpoint, on a branch now discarded: retake it

    eval_episodes = config.eval_episodes
    medium_target = config.medium_fraction * EXPERT_RETURN_TARGETS[config.env_id]

    def checkpoint() -> None:
        step = int(model.num_timesteps)
        if step == state["checkpoint_step"] and (run_dir / f"model_step{step}.zip").is_file():
            return
        save_buffer(model.replay_buffer, run_dir / f"buffer_step{step}.npz")
        write_with(run_dir / f"model_step{step}.zip", lambda stream: model.save(stream))
        previous = state["checkpoint_step"]
        state["checkpoint_step"] = step
        state["config"] = asdict(config)
        write_json(run_dir / "state.json", state)  # the commit point: only now does the new checkpoint count
        if previous != step:
            for stale in (f"buffer_step{previous}.npz", f"model_step{previous}.zip"):
                (run_dir / stale).unlink(missing_ok=True)

    def measure(payload: dict, step: int, log_name: str) -> dict:
        """Evaluate an actor snapshot on the training evaluation seed and append the record to ``log_name``."""
        returns = evaluate_policy(actor_from_payload(payload), config.env_id, eval_episodes, seed=10_000)
        record = {
            "step": step,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "episodes": eval_episodes,
            "time": time.time(),
        }
        with open(run_dir / log_name, "a") as log:
            log.write(json.dumps(record) + "\n")
        return record

    def evaluate() -> dict:
        step = int(model.num_timesteps)
        payload = export_actor(model, config.env_id)
        write_with(run_dir / "actors" / f"step{step}.pt", lambda stream: torch.save(payload, stream))
        record = measure(payload, step, "evaluations.jsonl")
        if state["medium_step"] is None and record["return_mean"] >= medium_target:
            take_medium(record)
        for stale in (run_dir / "actors" / "fine").glob("step*.pt"):  # fine snapshots serve only the search
            if int(stale.stem[4:]) <= step:
                stale.unlink()
        return record

    def take_medium(crossing: dict) -> None:
        """Returns can jump past a third of the target between evaluations: evaluate the fine snapshots since
        the previous evaluation and take the one whose return is closest (in ratio) to the medium target."""
        previous = [e for e in read_evaluations(run_dir) if e["step"] < crossing["step"]][-1:]
        candidates = previous + [crossing]
        lower = previous[0]["step"] if previous else 0
        for path in sorted((run_dir / "actors" / "fine").glob("step*.pt"), key=lambda p: int(p.stem[4:])):
            if lower < int(path.stem[4:]) < crossing["step"]:
                record = measure(torch.load(path, weights_only=False), int(path.stem[4:]), "medium_search.jsonl")
                os.replace(path, run_dir / "actors" / path.name)  # keep it beside the regular snapshots
                candidates.append(record)
        chosen = min(candidates, key=lambda e: abs(np.log(max(e["return_mean"], 1.0) / medium_target)))
        # D4RL's medium-replay: everything the agent saw up to the medium checkpoint (the buffer never wraps,
        # so that is the buffer's first medium_step rows).
        arrays = {k: v[: chosen["step"]] for k, v in buffer_arrays(model.replay_buffer).items()}
        write_with(run_dir / "medium_replay.npz", lambda stream: np.savez_compressed(stream, **arrays))
        state["medium_step"] = int(chosen["step"])
        state["medium_return"] = float(chosen["return_mean"])
        write_json(run_dir / "state.json", state)

    def snapshot() -> None:
        payload = export_actor(model, config.env_id)
        path = run_dir / "actors" / "fine" / f"step{int(model.num_timesteps)}.pt"
        write_with(path, lambda stream: torch.save(payload, stream))

    class Bookkeeping(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.bar = None
            self.last = read_evaluations(run_dir)[-1:] or [{}]

        def _on_training_start(self) -> None:
            if progress:
                self.bar = tqdm(
                    total=config.total_steps,
                    initial=int(model.num_timesteps),
                    unit="step",
                    desc=config.env_id,
                    mininterval=30,
                    file=sys.stderr,
                )

        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            # SB3 stores a step's transition after on_step; at rollout end (one step: train_freq=1) the buffer
            # holds all num_timesteps transitions, so a checkpoint at step N holds exactly N.
            step = int(model.num_timesteps)
            if state["medium_step"] is None and step % config.snapshot_every == 0 and step % config.eval_every:
                snapshot()
            if step % config.eval_every == 0:
                self.last = [evaluate()]
            if step % config.checkpoint_every == 0:
                checkpoint()
            if self.bar is not None:
                self.bar.update(step - self.bar.n)
                if step % 1000 == 0 and self.last[0]:
                    self.bar.set_postfix(eval_return=f"{self.last[0]['return_mean']:.0f}", refresh=False)

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    remaining = config.total_steps - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=Bookkeeping(), reset_num_timesteps=False)
    checkpoint()
    env.close()
    return run_dir


# ----------------------------------------------------------------------------- export to behaviours/


def _as_fedora_command(command: str | None) -> str | None:
    """``/path/to/venv/bin/fedora data train-behaviour ...`` -> ``fedora data train-behaviour ...``."""
    if command is None:
        return None
    program, _, rest = command.partition(" ")
    return f"fedora {rest}" if Path(program).name == "fedora" else command


def _manifest(env_id: str, level: str, state: dict | None, step: int | None, returns: np.ndarray, extra: dict) -> dict:
    return {
        "env_id": env_id,
        "level": level,
        "algorithm": "TD3 (stable-baselines3)" if level != "random" else "uniform random actions",
        "command": _as_fedora_command(state["command"]) if state else None,  # the training run's command
        "export_command": _as_fedora_command(" ".join(shlex.quote(a) for a in sys.argv)),
        "seed": state["config"]["seed"] if state else None,
        "env_steps": step,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "eval_episodes": int(len(returns)),
        "eval_seed": EXPORT_EVAL_SEED,
        "versions": (state or {}).get("versions", library_versions()),
        "measured_with": library_versions(),
        **extra,
    }


MEDIUM_CANDIDATES = 3  # snapshots re-measured on fresh episodes when choosing medium


def _measure_snapshot(run_dir: Path, env_id: str, step: int, episodes: int) -> tuple[dict, np.ndarray]:
    payload = torch.load(run_dir / "actors" / f"step{step}.pt", weights_only=False)
    return payload, evaluate_policy(actor_from_payload(payload), env_id, episodes, seed=EXPORT_EVAL_SEED)


def _snapshot_evaluations(run_dir: Path, up_to_step: int) -> list[dict]:
    """Every evaluated actor snapshot on disk up to ``up_to_step``: the regular evaluations and the medium
    search's."""
    records = {e["step"]: e for e in read_evaluations(run_dir)}
    search = run_dir / "medium_search.jsonl"
    if search.is_file():
        for line in search.read_text().splitlines():
            if line.strip():
                records.setdefault(json.loads(line)["step"], json.loads(line))
    return [
        record
        for step, record in sorted(records.items())
        if step <= up_to_step and (run_dir / "actors" / f"step{step}.pt").is_file()
    ]


def select_medium(run_dir: Path, env_id: str, target: float, episodes: int) -> tuple[int, dict, np.ndarray]:
    """The snapshot whose return is closest in ratio to ``target``: the :data:`MEDIUM_CANDIDATES` nearest by
    their training evaluation, re-measured on fresh episodes (training evaluations are noisy). Only snapshots
    up to the latest checkpoint count: its buffer must hold the medium-replay data."""

    def distance(value: float) -> float:
        return abs(float(np.log(max(value, 1.0) / target)))

    checkpoint_step = read_state(run_dir)["checkpoint_step"]
    nearest = sorted(_snapshot_evaluations(run_dir, checkpoint_step), key=lambda e: distance(e["return_mean"]))[:MEDIUM_CANDIDATES]
    measured = [(e["step"], *_measure_snapshot(run_dir, env_id, e["step"], episodes)) for e in nearest]
    return min(measured, key=lambda m: distance(m[2].mean()))


def write_medium_replay(run_dir: Path, medium_step: int) -> None:
    """D4RL's medium-replay: everything the agent saw up to the medium checkpoint. The buffer never wraps, so
    that is the first ``medium_step`` rows of the latest buffer checkpoint."""
    state = read_state(run_dir)
    with np.load(run_dir / f"buffer_step{state['checkpoint_step']}.npz") as buffer:
        arrays = {name: buffer[name][:medium_step] for name in buffer.files}
    write_with(run_dir / "medium_replay.npz", lambda stream: np.savez_compressed(stream, **arrays))


def export_behaviours(
    env_id: str,
    run_dir: Path,
    out_dir: Path,
    eval_episodes: int = 10,
    random_episodes: int = 100,
    with_medium_replay: bool = False,
) -> list[Path]:
    """Write ``out_dir/<env>/<level>.pt`` + ``.json`` for the levels the run has reached, re-measuring each
    return on fresh episodes: ``random`` (uniform actions, ``random_episodes`` episodes: the normalized-score
    floor) always; ``expert`` (the best evaluated snapshot) only if it meets :data:`EXPERT_RETURN_TARGETS`;
    ``medium``: with an expert, the snapshot nearest ``medium_fraction`` x the expert's measured return (and the
    run's ``medium_replay.npz`` rewritten to match); without one, the training run's pick against the target.
    With ``with_medium_replay`` the medium-replay buffer is copied too (tens of MB, so opt-in; without it builds
    read the run directory's copy)."""
    run_dir, target_dir = Path(run_dir), Path(out_dir) / env_id
    state = read_state(run_dir)
    evaluations = read_evaluations(run_dir)
    written: list[Path] = []
    random_returns = evaluate_policy(None, env_id, random_episodes, seed=EXPORT_EVAL_SEED)
    write_json(target_dir / "random.json", _manifest(env_id, "random", None, 0, random_returns, {"policy": None}))
    written.append(target_dir / "random.json")
    if state is None or not evaluations:
        return written

    def write_level(level: str, step: int, payload: dict, returns: np.ndarray, extra: dict) -> None:
        write_with(target_dir / f"{level}.pt", lambda stream: torch.save(payload, stream))
        write_json(target_dir / f"{level}.json", _manifest(env_id, level, state, step, returns, extra))
        written.extend([target_dir / f"{level}.pt", target_dir / f"{level}.json"])

    best = max(evaluations, key=lambda e: e["return_mean"])
    payload, expert_returns = _measure_snapshot(run_dir, env_id, best["step"], eval_episodes)
    medium_fraction = state["config"]["medium_fraction"]
    if expert_returns.mean() >= EXPERT_RETURN_TARGETS[env_id]:
        write_level("expert", best["step"], payload, expert_returns, {"expert_target": EXPERT_RETURN_TARGETS[env_id]})
        medium_step, payload, medium_returns = select_medium(
            run_dir, env_id, medium_fraction * expert_returns.mean(), eval_episodes
        )
        selection = (
            f"of the {MEDIUM_CANDIDATES} actor snapshots whose training evaluations were closest in ratio to "
            f"{medium_fraction:.3f} x the expert's measured return {expert_returns.mean():.0f}, the closest on "
            "fresh episodes"
        )
        if medium_step != state.get("medium_step"):
            write_medium_replay(run_dir, medium_step)
            state.update(medium_step=medium_step, medium_return=float(medium_returns.mean()))
            write_json(run_dir / "state.json", state)
    elif state.get("medium_step") is not None:
        medium_step = state["medium_step"]
        payload, medium_returns = _measure_snapshot(run_dir, env_id, medium_step, eval_episodes)
        selection = (
            f"actor snapshot whose return is closest in ratio to {medium_fraction:.3f} x expert target "
            f"{EXPERT_RETURN_TARGETS[env_id]:.0f}, searched when an evaluation first crossed it"
        )
    else:
        return written
    medium_replay = (
        "the TD3 replay buffer up to this checkpoint: medium_replay.npz in the run directory, "
        "behaviours/<env>/medium-replay.npz if exported with --with-medium-replay"
    )
    write_level("medium", medium_step, payload, medium_returns, {"selection": selection, "medium_replay": medium_replay})
    if with_medium_replay:
        with open(run_dir / "medium_replay.npz", "rb") as source:
            write_with(target_dir / "medium-replay.npz", lambda stream: shutil.copyfileobj(source, stream))
        written.append(target_dir / "medium-replay.npz")
    return written
