"""Datasets of a system the project does not ship, in the three formats a client may hold (tests and docs).

Observations [x, y, v] of a toy 2-D system; actions in asymmetric bounds low=[-1, 0], high=[1, 3].
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import torch
import yaml

from common.algorithm.packing import unpack_into
from common.data.formats import load_source
from common.data.normalization import STD_EPSILON
from common.runs.config import load_config
from common.runs.recorder import checkpoint_normalization, numpy_policy
from common.runs.server import FederatedServer

REPO = Path(__file__).resolve().parents[1]
LOW, HIGH = np.array([-1.0, 0.0], dtype=np.float32), np.array([1.0, 3.0], dtype=np.float32)


def episodes(seed: int, count: int, length: int, obs_dim: int = 3) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        actions = rng.uniform(LOW, HIGH, size=(length, 2)).astype(np.float32)
        observations = np.cumsum(rng.normal(size=(length + 1, obs_dim)), axis=0).astype(np.float32) * 0.1
        rewards = (-np.abs(observations[1:, 0]) + 0.1 * actions[:, 1]).astype(np.float32)
        out.append(
            {
                "observations": observations,
                "actions": actions,
                "rewards": rewards,
                "terminations": np.zeros(length, dtype=bool),
                "truncations": np.eye(1, length, length - 1, dtype=bool)[0],
            }
        )
    return out


def flat(eps: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {
        "observations": np.concatenate([e["observations"][:-1] for e in eps]),
        "next_observations": np.concatenate([e["observations"][1:] for e in eps]),
        "actions": np.concatenate([e["actions"] for e in eps]),
        "rewards": np.concatenate([e["rewards"] for e in eps]),
        "terminals": np.concatenate([e["terminations"] for e in eps]).astype(np.float32),
        "timeouts": np.concatenate([e["truncations"] for e in eps]).astype(np.float32),
    }


def write_npz(path: Path, eps: list[dict[str, np.ndarray]]) -> Path:
    np.savez(path, **flat(eps))
    return path


def write_d4rl(path: Path, eps: list[dict[str, np.ndarray]], **replace: np.ndarray) -> Path:
    """D4RL's layout: observations, actions, rewards, terminals, timeouts (s' is the next row)."""
    arrays = {k: v for k, v in flat(eps).items() if k != "next_observations"}
    arrays.update(replace)
    with h5py.File(path, "w") as file:
        for key, value in arrays.items():
            file.create_dataset(key, data=value)
    return path


def write_minari(root: Path, dataset_id: str, eps: list[dict[str, np.ndarray]], obs_dim: int = 3) -> Path:
    """A Minari dataset directory, its action space the asymmetric box."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    os.environ["MINARI_DATASETS_PATH"] = str(root)
    buffers = [
        EpisodeBuffer(
            id=i,
            observations=e["observations"],
            actions=e["actions"],
            rewards=e["rewards"],
            terminations=e["terminations"],
            truncations=e["truncations"],
        )
        for i, e in enumerate(eps)
    ]
    minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        algorithm_name="random",
        author="me",
        description="my robot",
        observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
        action_space=gym.spaces.Box(LOW, HIGH, dtype=np.float32),
        data_format="hdf5",
    )
    return root / dataset_id


def fedora(cwd: Path, *arguments: str, timeout: int = 900) -> subprocess.CompletedProcess:
    """``fedora ARGUMENTS`` in a subprocess run in ``cwd``, with a Minari datasets directory of its own."""
    env = dict(
        os.environ,
        PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
        MINARI_DATASETS_PATH=str(cwd / "minari"),
    )
    return subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", *arguments],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def write_config(path: Path, clients: dict[str, str], **extra) -> Path:
    """A tiny `task: offline` config over ``clients`` (name: dataset path), its runs beside it."""
    values = {
        "task": "offline",
        "rounds": 2,
        "local_epochs": 1,
        "hidden_sizes": [16, 16],
        "batch_size": 64,
        "client_datasets": clients,
        "output_dir": str(path.parent / "runs"),
        **extra,
    }
    path.write_text(yaml.safe_dump(values))
    return path


def pooled_from_files(clients: dict[str, str]) -> tuple[np.ndarray, np.ndarray]:
    """What TD3-BC computes on the pooled data: numpy's mean and std over every client's observations, + 1e-3."""
    observations = np.concatenate([load_source(path).observations for path in clients.values()]).astype(np.float64)
    return observations.mean(axis=0), observations.std(axis=0) + STD_EPSILON


def check_recorded(run_dir: Path, clients: dict[str, str]) -> None:
    """policy.npz and the checkpoint hold the pooled data's mean and std; the numpy loader's action on raw s is
    the torch actor's on (s - mean) / std."""
    mean, std = pooled_from_files(clients)
    exported = np.load(run_dir / "policy.npz")
    np.testing.assert_allclose(exported["observation_mean"], mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(exported["observation_std"], std, rtol=1e-9, atol=1e-9)
    checkpointed = checkpoint_normalization(run_dir / "checkpoints" / "latest.pt")
    assert checkpointed is not None
    np.testing.assert_array_equal(checkpointed.mean, exported["observation_mean"])
    np.testing.assert_array_equal(checkpointed.std, exported["observation_std"])

    config = load_config(run_dir / "config.yaml")
    server = FederatedServer.start(config, run_dir)  # resumes from the checkpoint: no client is asked again
    assert server.normalization is not None and not server.wants_observation_moments
    np.testing.assert_array_equal(server.normalization.mean, checkpointed.mean)
    actor = server.spec.actor()
    unpack_into(actor, server.actor_vector)
    raw = np.concatenate([load_source(path).observations[:50] for path in clients.values()])
    with torch.no_grad():
        expected = actor(torch.as_tensor(((raw - mean) / std).astype(np.float32))).numpy()
    np.testing.assert_allclose(numpy_policy(run_dir / "policy.npz")(raw), expected, rtol=1e-5, atol=1e-5)
    assert not np.allclose(expected, actor(torch.as_tensor(raw)).detach().numpy(), atol=1e-3)  # it matters
