"""Online training of the behaviour policies that generate the offline datasets (D4RL's recipe, on MuJoCo v5).

D4RL's levels: ``expert`` is the fully trained policy, ``medium`` a checkpoint reaching about one third of
the expert's return, ``medium-replay`` what the agent saw up to the medium checkpoint, ``random`` uniform
actions. We train TQC (sbx-rl, JAX: about 1.6x SB3 TD3's env steps/s on one CPU thread and more sample
efficient). A run lives in two places:

committed, ``behaviour-training/<env>/`` (small; a fresh clone resumes from it):

    run.json             config, command, versions, checkpoint step, resumes, best evaluation
    learner.msgpack      the checkpoint: actor, critics, target critics, entropy coefficient, optimiser states,
                         JAX keys and step counters (flax serialization; no replay buffer; ~3.4 MB), overwritten
    evaluations.jsonl    one line per evaluation: step, return mean/std over ``eval_episodes`` episodes
    actors/step<N>.pt    actor snapshots in the committed-actor format (:mod:`common.tasks.mujoco.policies`)
                         plus the log-std head, so a rollout can explore as TQC did: every evaluation while
                         returns are below :data:`FINE_SNAPSHOTS_UNTIL` x the expert target (where medium and
                         medium-replay lie), every ``snapshot_every`` steps after (~0.3 MB each)
    actors/best.pt       the best-evaluated actor so far (the expert candidate), overwritten

local, ``.behaviour-runs/<env>__tqc__<seed>/buffer.npz`` (git-ignored, hundreds of MB): the replay buffer at
the checkpoint step, for an exact resume on the same machine. Resuming from committed state alone refills the
buffer by rolling out the committed snapshots in order, each over the steps it was trained on
(:func:`common.tasks.mujoco.replay.rollout_snapshots`): the same approximation of the agent's history that
medium-replay uses, a documented deviation from an uninterrupted run.

Reproduction tooling, apart from the library a client imports at run time. ``sbx`` / ``jax`` (the ``train``
extra) are imported only inside the functions that train.
"""

from __future__ import annotations

import json
import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tqdm import tqdm

from common.algorithm.device import torch_threads
from common.files import write_json, write_with
from common.tasks.base import episode_outcomes
from common.tasks.mujoco import HALFCHEETAH, HOPPER, WALKER2D
from common.tasks.mujoco.levels import BEHAVIOUR_RUNS_DIR
from common.tasks.mujoco.policies import ACTOR_FORMAT, actor_from_payload, load_behaviour_policy
from common.tasks.mujoco.replay import BUFFER_FIELDS, rollout_snapshots, snapshot_schedule

TASKS_BY_ENV = {task.env_id: task for task in (HOPPER, HALFCHEETAH, WALKER2D)}
SUPPORTED_ENVS = tuple(TASKS_BY_ENV)
ALGORITHM = "TQC (sbx-rl)"
# D4RL's level: a policy must reach this to be committed as ``expert`` (D4RL's references: 3234 / 4592 / 12135).
EXPERT_RETURN_TARGETS = {"Hopper-v5": 3200.0, "HalfCheetah-v5": 10000.0, "Walker2d-v5": 4500.0}
# Snapshots at every evaluation until one reaches this fraction of the expert target: 1.5x the medium level,
# so the snapshots that medium is chosen from, and that medium-replay rolls out, are 10k steps apart.
FINE_SNAPSHOTS_UNTIL = 0.5
# Training evaluates on seed 10000; manifests report returns on fresh episodes (no winner's curse).
EXPORT_EVAL_SEED = 20_000
COMMITTED_RUNS_DIR = Path(__file__).resolve().parent.parent / "behaviour-training"


@dataclass
class BehaviourTrainingConfig:
    # what to train
    env_id: str = "Hopper-v5"
    seed: int = 0
    total_steps: int = 1_000_000  # environment steps; the replay buffer holds all of them (never wraps)
    # TQC (Kuznetsov et al. 2020; rl-baselines3-zoo's MuJoCo settings)
    learning_rate: float = 3e-4
    batch_size: int = 256
    learning_starts: int = 10_000  # uniform random actions before the first update
    n_quantiles: int = 25
    top_quantiles_to_drop_per_net: int = 2
    n_critics: int = 2
    hidden_sizes: tuple[int, ...] = (256, 256)
    gamma: float = 0.99
    tau: float = 0.005
    # bookkeeping
    checkpoint_every: int = 10_000  # env steps between checkpoints (learner state + local buffer)
    eval_every: int = 10_000  # env steps between evaluations
    eval_episodes: int = 10
    snapshot_every: int = 50_000  # committed actor snapshots once past the fine-snapshot span
    medium_fraction: float = 1.0 / 3.0


def config_from_dict(values: dict) -> BehaviourTrainingConfig:
    known = {f.name for f in fields(BehaviourTrainingConfig)}
    config = BehaviourTrainingConfig(**{k: v for k, v in values.items() if k in known})
    config.hidden_sizes = tuple(config.hidden_sizes)
    return config


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__}
    for name in ("gymnasium", "mujoco", "sbx-rl", "jax", "flax"):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return versions


def run_dirs(env_id: str, seed: int, committed_root: Path | None = None, local_root: Path | None = None):
    """(committed dir, local dir) of a run. Seed 0 is ``behaviour-training/<env>``, others ``<env>__seed<N>``."""
    name = env_id if seed == 0 else f"{env_id}__seed{seed}"
    return (
        Path(committed_root or COMMITTED_RUNS_DIR) / name,
        Path(local_root or BEHAVIOUR_RUNS_DIR) / f"{env_id}__tqc__{seed}",
    )


def evaluate_policy(
    act: Callable[[np.ndarray], np.ndarray] | None, env_id: str, episodes: int = 10, seed: int = 10_000
) -> np.ndarray:
    """Undiscounted return of ``episodes`` episodes (``act=None``: uniform random actions), stepped in
    lock-step so the actor runs on batches."""
    act = act or load_behaviour_policy(env_id, "random", seed=seed)
    with torch_threads(1):  # small batches: extra threads only spin on a busy machine
        return episode_outcomes(TASKS_BY_ENV[env_id], lambda observations, _: act(observations), episodes, seed)[0]


# ----------------------------------------------------------------------------- the run's files


def read_state(run_dir: Path) -> dict | None:
    path = Path(run_dir) / "run.json"
    return json.loads(path.read_text()) if path.is_file() else None


def read_evaluations(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / "evaluations.jsonl"
    if not path.is_file():
        return []
    latest: dict[int, dict] = {}  # after a resume a step may be evaluated again: the newest line wins
    for line in path.read_text().splitlines():
        if line.strip():
            record = json.loads(line)
            latest[record["step"]] = record
    return [latest[step] for step in sorted(latest)]


def export_actor(model, env_id: str) -> dict:
    """The TQC actor as a committed-actor payload: hidden layers + mean head (``tanh(mean)`` is the
    deterministic action), and the log-std head beside it (``log_std_head``) for exploring rollouts."""
    params = model.policy.actor_state.params["params"]
    dense = sorted((name for name in params if name.startswith("Dense_")), key=lambda name: int(name[6:]))
    *hidden_names, mean_name, log_std_name = dense  # SquashedGaussianActor: hidden..., mean, log_std

    def linear(name: str) -> dict[str, torch.Tensor]:
        kernel = np.asarray(params[name]["kernel"], dtype=np.float32)  # flax [in, out]; torch [out, in]
        bias = np.asarray(params[name]["bias"], dtype=np.float32)
        return {"weight": torch.from_numpy(kernel.T.copy()), "bias": torch.from_numpy(bias.copy())}

    state_dict = {}
    for index, name in enumerate([*hidden_names, mean_name]):  # Sequential(Linear, ReLU, ..., Linear, Tanh)
        for key, value in linear(name).items():
            state_dict[f"{2 * index}.{key}"] = value
    space = model.action_space
    return {
        "format": ACTOR_FORMAT,
        "env_id": env_id,
        "obs_dim": int(state_dict["0.weight"].shape[1]),
        "action_dim": int(space.shape[0]),
        "hidden_sizes": [int(params[name]["bias"].shape[0]) for name in hidden_names],
        "action_low": np.asarray(space.low, dtype=np.float32).tolist(),
        "action_high": np.asarray(space.high, dtype=np.float32).tolist(),
        "state_dict": state_dict,
        "log_std_head": linear(log_std_name),
        "num_timesteps": int(model.num_timesteps),
    }


def _learner_states(model) -> dict:
    """Everything a resume needs but the buffer, counters included: one file is one consistent checkpoint."""
    policy = model.policy
    return {
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episodes": int(model._episode_num),
        "actor": policy.actor_state,
        "qf1": policy.qf1_state,
        "qf2": policy.qf2_state,
        "ent_coef": model.ent_coef_state,
        "key": model.key,
        "policy_key": policy.key,
        "noise_key": policy.noise_key,
    }


def save_learner(model, path: Path) -> None:
    from flax import serialization  # the `train` extra

    data = serialization.to_bytes(_learner_states(model))
    write_with(path, lambda stream: stream.write(data))


def restore_learner(model, path: Path) -> int:
    """Restore ``model`` from :func:`save_learner`'s file; return its step."""
    from flax import serialization

    try:
        states = serialization.from_bytes(_learner_states(model), Path(path).read_bytes())
    except (ValueError, KeyError) as error:
        raise ValueError(f"{path}: not this run's learner state ({error})") from None
    policy = model.policy
    policy.actor_state, policy.qf1_state, policy.qf2_state = states["actor"], states["qf1"], states["qf2"]
    model.ent_coef_state, model.key = states["ent_coef"], states["key"]
    policy.key, policy.noise_key = states["policy_key"], states["noise_key"]
    model.num_timesteps, model._n_updates = int(states["num_timesteps"]), int(states["n_updates"])
    model._episode_num = int(states["episodes"])
    return model.num_timesteps


def buffer_arrays(buffer) -> dict[str, np.ndarray]:
    """The filled rows of an SB3 ReplayBuffer (single env; the buffer never wraps in our runs)."""
    size = buffer.buffer_size if buffer.full else buffer.pos
    return {name: getattr(buffer, name)[:size, 0].copy() for name in BUFFER_FIELDS}


def fill_buffer(buffer, arrays: dict[str, np.ndarray]) -> None:
    size = len(arrays["rewards"])
    for name in BUFFER_FIELDS:
        getattr(buffer, name)[:size, 0] = arrays[name]
    buffer.pos = size % buffer.buffer_size
    buffer.full = size >= buffer.buffer_size
    if size:
        # The interrupted episode ends here: mark it truncated (a boundary, not a terminal, for the TD target).
        last = (buffer.pos - 1) % buffer.buffer_size
        if not buffer.dones[last, 0]:
            buffer.dones[last, 0] = 1.0
            buffer.timeouts[last, 0] = 1.0


def save_buffer(buffer, path: Path, step: int) -> None:
    arrays = buffer_arrays(buffer)
    write_with(path, lambda stream: np.savez(stream, step=np.int64(step), **arrays))


def load_buffer(path: Path, step: int) -> dict[str, np.ndarray] | None:
    """The local buffer if it is the one saved at ``step`` (else None: it belongs to another checkpoint)."""
    if not Path(path).is_file():
        return None
    with np.load(path) as archive:
        if int(archive["step"]) != step:
            return None
        return {name: archive[name] for name in BUFFER_FIELDS}


# ----------------------------------------------------------------------------- training


def make_model(config: BehaviourTrainingConfig, env):
    from sbx import TQC  # the `train` extra

    return TQC(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        buffer_size=config.total_steps,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        tau=config.tau,
        top_quantiles_to_drop_per_net=config.top_quantiles_to_drop_per_net,
        policy_kwargs={
            "net_arch": list(config.hidden_sizes),
            "n_quantiles": config.n_quantiles,
            "n_critics": config.n_critics,
        },
        seed=config.seed,
        verbose=0,
    )


def _resume_config(state: dict, config: BehaviourTrainingConfig, run_dir: Path) -> BehaviourTrainingConfig:
    saved = config_from_dict(state["config"])
    if saved.env_id != config.env_id or saved.seed != config.seed:
        raise ValueError(
            f"{run_dir / 'run.json'}: run was for {saved.env_id} seed {saved.seed}, not {config.env_id} seed "
            f"{config.seed}; use another --run-dir"
        )
    # training hyper-parameters stay the run's; the budget may grow and the bookkeeping intervals may change
    return config_from_dict(
        {
            **asdict(saved),
            "total_steps": max(saved.total_steps, config.total_steps),
            "checkpoint_every": config.checkpoint_every,
            "eval_every": config.eval_every,
        }
    )


def train_behaviour(config: BehaviourTrainingConfig, run_dir: Path, local_dir: Path, progress: bool = True) -> Path:
    """Train (or resume) TQC on ``config.env_id``; committed state in ``run_dir``, the replay buffer in
    ``local_dir``. Safe to kill at any time: the next call resumes from the last checkpoint."""
    if config.env_id not in SUPPORTED_ENVS:
        raise ValueError(f"env_id: unknown environment '{config.env_id}' (expected one of {', '.join(SUPPORTED_ENVS)})")
    torch.set_num_threads(1)
    run_dir, local_dir = Path(run_dir), Path(local_dir)
    (run_dir / "actors").mkdir(parents=True, exist_ok=True)
    state = read_state(run_dir)
    command = " ".join(shlex.quote(a) for a in sys.argv)
    env = gym.make(config.env_id)
    if state is None:
        model = make_model(config, env)
        state = {
            "config": asdict(config),
            "algorithm": ALGORITHM,
            "command": command,
            "checkpoint_step": 0,
            "fine_snapshots_until": None,
            "started": time.time(),
            "versions": library_versions(),
            "resumes": [],
        }
    else:
        config = _resume_config(state, config, run_dir)
        model = make_model(config, env)
        # the learner file is the checkpoint (run.json may be a step behind if a commit caught it between writes)
        step = restore_learner(model, run_dir / "learner.msgpack")
        model.set_random_seed(config.seed + step)  # fresh but reproducible randomness after a resume
        arrays = load_buffer(local_dir / "buffer.npz", step)
        how = "local buffer"
        if arrays is None:
            arrays = rollout_snapshots(
                config.env_id,
                snapshot_schedule(run_dir / "actors", step),
                step,
                config.learning_starts,
                seed=config.seed + step,
            )
            how = "buffer refilled by rolling out the committed snapshots"
        fill_buffer(model.replay_buffer, arrays)
        state["resumes"].append({"step": step, "how": how, "time": time.time(), "versions": library_versions()})
    bookkeeping = _Bookkeeping(model, config, state, run_dir, local_dir)
    remaining = config.total_steps - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=bookkeeping.callback(progress), reset_num_timesteps=False)
    bookkeeping.checkpoint()
    env.close()
    return run_dir


class _Bookkeeping:
    """Evaluations, actor snapshots and checkpoints at the step boundaries, from an SB3 callback."""

    def __init__(self, model, config: BehaviourTrainingConfig, state: dict, run_dir: Path, local_dir: Path):
        self.model, self.config, self.state, self.run_dir, self.local_dir = model, config, state, run_dir, local_dir
        self.last = (read_evaluations(run_dir)[-1:] or [{}])[0]

    def checkpoint(self) -> None:
        model, state = self.model, self.state
        step = int(model.num_timesteps)
        if step == state["checkpoint_step"] and (self.run_dir / "learner.msgpack").is_file():
            return
        save_buffer(model.replay_buffer, self.local_dir / "buffer.npz", step)
        save_learner(model, self.run_dir / "learner.msgpack")
        state.update(checkpoint_step=step, config=asdict(self.config))
        write_json(self.run_dir / "run.json", state)

    def evaluate(self) -> None:
        model, config, state = self.model, self.config, self.state
        step = int(model.num_timesteps)
        payload = export_actor(model, config.env_id)
        returns = evaluate_policy(actor_from_payload(payload), config.env_id, config.eval_episodes, seed=10_000)
        record = {
            "step": step,
            "return_mean": float(returns.mean()),
            "return_std": float(returns.std()),
            "episodes": config.eval_episodes,
            "time": time.time(),
        }
        fine = state["fine_snapshots_until"] is None
        if fine or step % config.snapshot_every == 0:
            write_with(self.run_dir / "actors" / f"step{step}.pt", lambda stream: torch.save(payload, stream))
        best = max(read_evaluations(self.run_dir), key=lambda e: e["return_mean"], default=None)
        if best is None or record["return_mean"] > best["return_mean"]:  # the expert candidate, overwritten
            write_with(self.run_dir / "actors" / "best.pt", lambda stream: torch.save(payload, stream))
            state["best"] = record
        if fine and record["return_mean"] >= FINE_SNAPSHOTS_UNTIL * EXPERT_RETURN_TARGETS[config.env_id]:
            state["fine_snapshots_until"] = step
        with open(self.run_dir / "evaluations.jsonl", "a") as log:
            log.write(json.dumps(record) + "\n")
        self.last = record

    def callback(self, progress: bool):
        from stable_baselines3.common.callbacks import BaseCallback

        bookkeeping, model, config = self, self.model, self.config

        class Callback(BaseCallback):
            bar = None

            def _on_training_start(self) -> None:
                if progress:
                    self.bar = tqdm(
                        total=config.total_steps,
                        initial=int(model.num_timesteps),
                        unit="step",
                        desc=config.env_id,
                        mininterval=60,
                        file=sys.stderr,
                    )

            def _on_step(self) -> bool:
                return True

            def _on_rollout_end(self) -> None:
                # SB3 stores a step's transition after on_step; at rollout end (one step: train_freq=1) the
                # buffer holds all num_timesteps transitions, so a checkpoint at step N holds exactly N.
                step = int(model.num_timesteps)
                if step % config.eval_every == 0:
                    bookkeeping.evaluate()
                if step % config.checkpoint_every == 0:
                    bookkeeping.checkpoint()
                if self.bar is not None:
                    self.bar.update(step - self.bar.n)
                    if step % 1000 == 0 and bookkeeping.last:
                        self.bar.set_postfix(eval_return=f"{bookkeeping.last['return_mean']:.0f}", refresh=False)

            def _on_training_end(self) -> None:
                if self.bar is not None:
                    self.bar.close()

        return Callback()


# ----------------------------------------------------------------------------- export to behaviours/

MEDIUM_CANDIDATES = 3  # snapshots re-measured on fresh episodes when choosing medium
# An evaluation below this fraction of medium's target after the run first reached it: it had not settled there.
MEDIUM_DIP = 2.0 / 3.0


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
        "algorithm": state["algorithm"] if state else "uniform random actions",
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


def _snapshots(run_dir: Path) -> dict[int, Path]:
    return {step: path for step, path in snapshot_schedule(Path(run_dir) / "actors", 1 << 62)}


def _measure(path: Path, env_id: str, episodes: int) -> np.ndarray:
    payload = torch.load(path, map_location="cpu", weights_only=True)
    return evaluate_policy(actor_from_payload(payload), env_id, episodes, seed=EXPORT_EVAL_SEED)


def select_medium(run_dir: Path, env_id: str, target: float, episodes: int, before_step: int) -> tuple[int, np.ndarray]:
    """D4RL's medium is its training run stopped early at about ``target``, on its way to the expert. A run can
    pass that level early in a local optimum it then leaves (TQC's Hopper at 50k steps stood still for all 1000
    steps: return 1041 +- 1, 0.3 m travelled; it fell back to 345-555 and hopped from 140k on), so medium is taken
    from the run's final ascent: the snapshots after its last training evaluation below :data:`MEDIUM_DIP` x
    ``target`` and before ``before_step`` (the expert's). Of those, the :data:`MEDIUM_CANDIDATES` nearest in ratio
    by training evaluation are re-measured on fresh episodes (a training evaluation is 10 noisy episodes) and the
    nearest is chosen; with no snapshot in that span, of all snapshots before ``before_step``."""

    def distance(value: float) -> float:
        return abs(float(np.log(max(value, 1.0) / target)))

    snapshots = _snapshots(run_dir)
    evaluations = [e for e in read_evaluations(run_dir) if e["step"] < before_step]
    ascent = max((e["step"] for e in evaluations if e["return_mean"] < MEDIUM_DIP * target), default=-1)
    pool = [e for e in evaluations if e["step"] > ascent and e["step"] in snapshots] or [
        e for e in evaluations if e["step"] in snapshots
    ]
    nearest = sorted(pool, key=lambda e: distance(e["return_mean"]))[:MEDIUM_CANDIDATES]
    measured = [(e["step"], _measure(snapshots[e["step"]], env_id, episodes)) for e in nearest]
    return min(measured, key=lambda m: distance(m[1].mean()))


def _copy(source: Path, target: Path) -> None:
    """Byte for byte: git stores one blob for a snapshot committed both here and in behaviour-training/."""
    data = Path(source).read_bytes()
    write_with(target, lambda stream: stream.write(data))


def export_behaviours(
    env_id: str, run_dir: Path, out_dir: Path, eval_episodes: int = 20, random_episodes: int = 100
) -> list[Path]:
    """Write ``out_dir/<env>/<level>.pt`` + ``.json`` for the levels the run has reached, each return measured
    on ``eval_episodes`` fresh episodes: ``random`` (uniform actions, ``random_episodes`` episodes: the
    normalized-score floor) always; ``expert`` (the best-evaluated actor) only if it meets
    :data:`EXPERT_RETURN_TARGETS`; ``medium``, a snapshot near ``medium_fraction`` x the expert's measured
    return (without an expert: x the target) from the run's final ascent (:func:`select_medium`);
    ``medium-replay``, the snapshots before medium (copied to
    ``medium-replay/``) and ``medium-replay.json``, which :func:`common.tasks.mujoco.replay.rollout_snapshots`
    rolls out into the level's data."""
    run_dir, target_dir = Path(run_dir), Path(out_dir) / env_id
    state = read_state(run_dir)
    written: list[Path] = []
    random_returns = evaluate_policy(None, env_id, random_episodes, seed=EXPORT_EVAL_SEED)
    write_json(target_dir / "random.json", _manifest(env_id, "random", None, 0, random_returns, {"policy": None}))
    written.append(target_dir / "random.json")
    if state is None or not (run_dir / "actors" / "best.pt").is_file():
        return written

    def write_level(level: str, source: Path, step: int, returns: np.ndarray, extra: dict) -> None:
        _copy(source, target_dir / f"{level}.pt")
        write_json(target_dir / f"{level}.json", _manifest(env_id, level, state, step, returns, extra))
        written.extend([target_dir / f"{level}.pt", target_dir / f"{level}.json"])

    config = config_from_dict(state["config"])
    best = run_dir / "actors" / "best.pt"
    best_step = int(torch.load(best, map_location="cpu", weights_only=True)["num_timesteps"])
    expert_returns = _measure(best, env_id, eval_episodes)
    target = EXPERT_RETURN_TARGETS[env_id]
    if expert_returns.mean() >= target:
        write_level(
            "expert",
            best,
            best_step,
            expert_returns,
            {"expert_target": target, "selection": "best training evaluation"},
        )
        medium_target = config.medium_fraction * float(expert_returns.mean())
    else:
        medium_target = config.medium_fraction * target
    medium_step, medium_returns = select_medium(run_dir, env_id, medium_target, eval_episodes, best_step)
    selection = (
        f"of the {MEDIUM_CANDIDATES} actor snapshots of the run's final ascent to step {best_step} whose training "
        f"evaluations were closest in ratio to {medium_target:.0f} ({config.medium_fraction:.3f} x the "
        f"{'expert' if expert_returns.mean() >= target else 'expert target'}), the closest on fresh episodes "
        f"(select_medium)"
    )
    write_level("medium", _snapshots(run_dir)[medium_step], medium_step, medium_returns, {"selection": selection})
    written.extend(export_medium_replay(env_id, run_dir, target_dir, state, medium_step))
    return written


def export_medium_replay(env_id: str, run_dir: Path, target_dir: Path, state: dict, medium_step: int) -> list[Path]:
    """``medium-replay/step<N>.pt`` (the snapshots before ``medium_step``) + ``medium-replay.json``; stale
    snapshots from an earlier export are removed."""
    config = config_from_dict(state["config"])
    schedule = snapshot_schedule(run_dir / "actors", medium_step)
    replay_dir = target_dir / "medium-replay"
    kept = {path.name for _, path in schedule}
    for stale in replay_dir.glob("*.pt"):
        if stale.name not in kept:
            stale.unlink()
    for _, path in schedule:
        _copy(path, replay_dir / path.name)
    arrays = rollout_snapshots(env_id, snapshot_schedule(replay_dir, medium_step), medium_step, config.learning_starts)
    ends = np.flatnonzero(arrays["dones"])
    episode_returns = [chunk.sum() for chunk in np.split(arrays["rewards"], ends + 1)[: len(ends)]]
    manifest = {
        "env_id": env_id,
        "level": "medium-replay",
        "algorithm": state["algorithm"],
        "command": _as_fedora_command(state["command"]),
        "env_steps": medium_step,
        "learning_starts": config.learning_starts,
        "snapshots": [path.name for _, path in schedule],
        "rollout": "uniform actions before learning_starts, then each snapshot's tanh-Gaussian policy from its "
        "step to the next snapshot's, one env without resets between snapshots (rollout_snapshots)",
        "episodes": len(episode_returns),
        "return_mean": float(np.mean(episode_returns)) if episode_returns else None,
        "measured_with": library_versions(),
    }
    write_json(target_dir / "medium-replay.json", manifest)
    return [replay_dir / name for name in sorted(kept)] + [target_dir / "medium-replay.json"]
