"""Offline datasets for the paper's MuJoCo tasks: built here from behaviour policies, stored in Minari's format.

Sources a client may name (:func:`load_source`):

* a Minari dataset id present on disk, e.g. ``fedora/hopper/expert-v0`` (built by :func:`build_dataset`) or
  ``mujoco/hopper/expert-v0`` (Farama's, if downloaded), under ``$MINARI_DATASETS_PATH``
  (default ``~/.minari/datasets``); a Minari dataset directory path works too;
* a D4RL-format HDF5 file (``*.hdf5`` / ``*.h5``);
* the project's own ``*.npz`` (:func:`common.data.save_npz`), e.g. a partition's ``client_<k>.npz``.

Levels follow D4RL: ``random`` (uniform actions), ``medium`` (a checkpoint at about a third of the expert's
return), ``expert`` (the trained policy), ``medium-replay`` (the training replay buffer up to the medium
checkpoint). Behaviour policies live in ``behaviours/<env>/<level>.pt`` + ``.json`` (see
:mod:`common.behaviour_training`); loading them needs torch only.

A Minari dataset on disk is ``<root>/<namespace>/<name>/data/{main_data.hdf5, metadata.json}``; in the HDF5
file each ``episode_<i>`` group holds ``observations`` [T+1, obs_dim], ``actions`` [T, act_dim], ``rewards``,
``terminations`` and ``truncations`` [T]. We write it with ``minari.create_dataset_from_buffers`` into a
staging directory and rename it into place, so an interrupted build leaves nothing that looks valid.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from common.atomic import write_json
from common.tasks import client_dataset_path
from common.data import DATASET_FIELDS, DatasetError, TransitionDataset, load_npz, save_npz, validate

LEVELS = ("random", "medium", "medium-replay", "expert")
ENV_FAMILIES = {"Hopper-v5": "hopper", "HalfCheetah-v5": "halfcheetah", "Walker2d-v5": "walker2d"}
# D4RL's published reference returns (random, expert) for its v2 MuJoCo datasets (d4rl/infos.py).
D4RL_REFERENCE_RETURNS = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
}
BEHAVIOURS_DIR = Path(__file__).resolve().parent.parent / "behaviours"
DATASET_NAMESPACE = "fedora"  # our built datasets: fedora/<family>/<level>-v0, apart from Farama's mujoco/...
PARTITION_MANIFEST = "manifest.json"
# Gaussian action-noise std per level when none is given, chosen on Hopper-v5 (28k-transition builds). The TD3
# expert is fragile under noise (dataset return 3085 noise-free, 3078 at 0.03, 2944 at 0.05, 2762 at 0.1), yet
# noise-free data teach an offline learner nothing about recovering: centralized TD3-BC, 100k steps on 50k expert
# transitions, ended at 34.8 normalized on noise-free data (evaluations swinging 31-93) and at 100.1 on 0.03 data.
# The medium policy falls at varied times by itself and noise 0.1 *raises* its return (1158 noise-free, 1154 at
# 0.05, 1325 at 0.1: 0.43 of the expert's), so it gets 0.05 and stays near a third of the expert (0.37).
DEFAULT_ACTION_NOISE = {"expert": 0.03, "medium": 0.05}
# The paper's client mixes (level -> number of clients).
PAPER_MIXES = {
    "expert5-medium5": {"expert": 5, "medium": 5},
    "expert25-medium25": {"expert": 25, "medium": 25},
    "expert25-random25": {"expert": 25, "random": 25},
    "expert12-medium12-random14-medium-replay12": {"expert": 12, "medium": 12, "random": 14, "medium-replay": 12},
}


# ----------------------------------------------------------------------------- names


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


def datasets_root() -> Path:
    """Where Minari datasets live: ``$MINARI_DATASETS_PATH``, default ``~/.minari/datasets`` (Minari's rule)."""
    return Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")


def dataset_id_for(env_id: str, level: str) -> str:
    return f"{DATASET_NAMESPACE}/{ENV_FAMILIES[resolve_env_id(env_id)]}/{check_level(level)}-v0"


# ----------------------------------------------------------------------------- behaviour policies


def load_behaviour_manifest(env_id: str, level: str, behaviours_dir: str | Path | None = None) -> dict:
    env_id, level = resolve_env_id(env_id), check_level(level)
    path = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id / f"{level}.json"
    if not path.is_file():
        raise DatasetError(
            f"{path}: no behaviour manifest for {env_id} {level} "
            f"(train with `fedora data train-behaviour {env_id}`, then `fedora data export-behaviour`)"
        )
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None


def load_behaviour_policy(
    env_id: str, level: str, behaviours_dir: str | Path | None = None, seed: int = 0
) -> Callable[[np.ndarray], np.ndarray]:
    """``obs batch [B, obs_dim] -> action batch [B, act_dim]``. ``random`` samples uniform actions from a
    generator seeded with ``seed``; ``medium`` / ``expert`` run the committed actor MLP (torch only, no SB3)."""
    import torch

    from common.behaviour_training import actor_from_payload

    env_id, level = resolve_env_id(env_id), check_level(level)
    if level == "medium-replay":
        raise DatasetError(f"level: '{level}' is a replay buffer, not a policy; it has no behaviour policy to load")
    if level == "random":
        import gymnasium as gym

        env = gym.make(env_id)  # only the action bounds are needed
        space = env.action_space
        env.close()
        low, high = space.low.astype(np.float32), space.high.astype(np.float32)
        rng = np.random.default_rng(seed)
        return lambda observations: rng.uniform(low, high, size=(len(observations), len(low))).astype(np.float32)
    path = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id / f"{level}.pt"
    if not path.is_file():
        raise DatasetError(
            f"{path}: no behaviour policy for {env_id} {level} "
            f"(train with `fedora data train-behaviour {env_id}`, then `fedora data export-behaviour`)"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
        return actor_from_payload(payload)
    except Exception as error:  # a truncated or foreign file: one clear error
        raise DatasetError(f"{path}: not a readable behaviour actor ({type(error).__name__}: {error})") from None


# ----------------------------------------------------------------------------- normalized score


def reference_returns(
    env_id: str, reference: str = "v5", behaviours_dir: str | Path | None = None
) -> tuple[float, float]:
    """(R_random, R_expert). ``d4rl``: D4RL's published v2 references; ``v5``: measured here, read from the
    ``random.json`` / ``expert.json`` behaviour manifests."""
    env_id = resolve_env_id(env_id)
    if reference == "d4rl":
        return D4RL_REFERENCE_RETURNS[ENV_FAMILIES[env_id]]
    if reference != "v5":
        raise DatasetError(f"reference: unknown reference '{reference}' (expected 'v5' or 'd4rl')")
    random_return = load_behaviour_manifest(env_id, "random", behaviours_dir)["return_mean"]
    expert_return = load_behaviour_manifest(env_id, "expert", behaviours_dir)["return_mean"]
    return float(random_return), float(expert_return)


def normalized_score(env_id: str, episode_return, reference: str = "v5", behaviours_dir: str | Path | None = None):
    """100 x (R - R_random) / (R_expert - R_random): 0 is a random policy, 100 the expert (D4RL's convention)."""
    random_return, expert_return = reference_returns(env_id, reference, behaviours_dir)
    score = 100.0 * (np.asarray(episode_return, dtype=np.float64) - random_return) / (expert_return - random_return)
    return float(score) if score.ndim == 0 else score


# ----------------------------------------------------------------------------- collecting episodes


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, unit="step", mininterval=1.0)


def collect_episodes(
    env_id: str,
    level: str,
    transitions: int,
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
) -> list[dict[str, np.ndarray]]:
    """Whole episodes, at least ``transitions`` steps in all, from the level's behaviour policy run in a
    gymnasium vector env. Deterministic in ``seed``: env ``i`` is reset with ``seed + i``, actions and noise
    come from generators seeded with ``seed``. Each episode: ``observations`` [T+1], ``actions``, ``rewards``,
    ``terminations``, ``truncations`` [T] (terminations and truncations kept apart)."""
    import torch

    env_id, level = resolve_env_id(env_id), check_level(level)
    if level == "medium-replay":
        return replay_episodes(env_id, behaviours_dir)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # batches of num_envs rows: extra threads only spin, 3x slower on a busy machine
    try:
        return _collect(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)
    finally:
        torch.set_num_threads(threads)


def level_action_noise(level: str, action_noise: float | None) -> float:
    """The noise std a level is collected with: ``action_noise`` if given, else :data:`DEFAULT_ACTION_NOISE`."""
    if level not in DEFAULT_ACTION_NOISE:
        return 0.0  # random actions need none; medium-replay is replayed, not collected
    return DEFAULT_ACTION_NOISE[level] if action_noise is None else float(action_noise)


def _collect(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress):
    import gymnasium as gym

    action_noise = level_action_noise(level, action_noise)

    policy = load_behaviour_policy(env_id, level, behaviours_dir, seed=seed)
    noise_rng = np.random.default_rng(seed + 1)
    envs = gym.vector.SyncVectorEnv(
        [lambda: gym.make(env_id) for _ in range(num_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    low, high = envs.single_action_space.low, envs.single_action_space.high
    observations, _ = envs.reset(seed=seed)
    running = [
        {"observations": [observations[i].copy()], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        for i in range(num_envs)
    ]
    episodes: list[dict[str, np.ndarray]] = []
    collected = 0
    bar = _progress(transitions, f"{env_id} {level}", progress)
    while collected < transitions:
        actions = policy(observations)
        if action_noise > 0:
            actions = np.clip(actions + action_noise * noise_rng.standard_normal(actions.shape), low, high)
        actions = actions.astype(envs.single_action_space.dtype)
        next_observations, rewards, terminations, truncations, infos = envs.step(actions)
        for i in range(num_envs):
            episode = running[i]
            done = bool(terminations[i] or truncations[i])
            episode["observations"].append(infos["final_obs"][i] if done else next_observations[i].copy())
            episode["actions"].append(actions[i])
            episode["rewards"].append(rewards[i])
            episode["terminations"].append(bool(terminations[i]))
            episode["truncations"].append(bool(truncations[i]))
            if done:
                if collected < transitions:
                    episodes.append({key: np.asarray(value) for key, value in episode.items()})
                    collected += len(episode["rewards"])
                    if bar is not None:
                        bar.update(len(episode["rewards"]))
                running[i] = {
                    "observations": [next_observations[i].copy()],
                    "actions": [],
                    "rewards": [],
                    "terminations": [],
                    "truncations": [],
                }
        observations = next_observations
    envs.close()
    if bar is not None:
        bar.close()
    return episodes


def medium_replay_path(env_id: str, behaviours_dir: str | Path | None = None) -> Path:
    """The medium-replay buffer: committed ``behaviours/<env>/medium-replay.npz`` or the training run's copy."""
    from common.behaviour_training import DEFAULT_RUNS_DIR

    env_id = resolve_env_id(env_id)
    committed = Path(behaviours_dir or BEHAVIOURS_DIR) / env_id / "medium-replay.npz"
    if committed.is_file():
        return committed
    return DEFAULT_RUNS_DIR / f"{env_id}__td3__0" / "medium_replay.npz"


def replay_episodes(env_id: str, behaviours_dir: str | Path | None = None) -> list[dict[str, np.ndarray]]:
    """Split the saved TD3 replay buffer (up to the medium checkpoint) into episodes, in collection order."""
    from common.behaviour_training import replay_to_transitions

    path = medium_replay_path(env_id, behaviours_dir)
    if not path.is_file():
        raise DatasetError(
            f"{path}: no medium-replay buffer for {env_id} "
            f"(it is saved when `fedora data train-behaviour {env_id}` reaches the medium checkpoint)"
        )
    try:
        with np.load(path) as archive:
            rows = replay_to_transitions({key: archive[key] for key in archive.files})
    except (OSError, ValueError, KeyError, EOFError) as error:
        raise DatasetError(f"{path}: not a readable replay buffer ({error})") from None
    dataset = validate(rows, str(path))
    episodes = []
    for start, stop in episode_bounds(dataset):
        episodes.append(
            {
                "observations": np.concatenate(
                    [dataset.observations[start:stop], dataset.next_observations[stop - 1 : stop]]
                ),
                "actions": dataset.actions[start:stop],
                "rewards": dataset.rewards[start:stop],
                "terminations": dataset.terminals[start:stop] > 0,
                # the buffer's final, unfinished episode ends by truncation
                "truncations": (dataset.timeouts[start:stop] > 0)
                | ((np.arange(start, stop) == stop - 1) & (dataset.terminals[start:stop] == 0)),
            }
        )
    return episodes


# ----------------------------------------------------------------------------- Minari datasets on disk


def _dataset_dir(dataset_id: str, root: Path | None = None) -> Path:
    return (root or datasets_root()) / dataset_id


def write_minari_dataset(
    dataset_id: str,
    episodes: list[dict[str, np.ndarray]],
    env_id: str,
    description: str,
    root: Path | None = None,
    overwrite: bool = False,
    ref_scores: tuple[float, float] | None = None,
) -> Path:
    """Write ``episodes`` as Minari dataset ``dataset_id`` under ``root``; atomic: staged, then renamed."""
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    root = Path(root or datasets_root())
    final = _dataset_dir(dataset_id, root)
    if final.exists() and not overwrite:
        raise DatasetError(f"{final}: dataset '{dataset_id}' already exists (pass overwrite=True / --overwrite)")
    root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=root, prefix=".staging-"))
    previous = os.environ.get("MINARI_DATASETS_PATH")
    try:
        os.environ["MINARI_DATASETS_PATH"] = str(staging)  # Minari resolves every path from this variable
        buffers = [
            EpisodeBuffer(
                id=i,
                observations=e["observations"],
                actions=e["actions"],
                rewards=e["rewards"],
                terminations=e["terminations"],
                truncations=e["truncations"],
            )
            for i, e in enumerate(episodes)
        ]
        scores = {"ref_min_score": ref_scores[0], "ref_max_score": ref_scores[1]} if ref_scores else {}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Minari warns about every unset optional metadata field
            minari.create_dataset_from_buffers(
                dataset_id=dataset_id,
                buffer=buffers,
                env=gym.spec(env_id),
                algorithm_name=description,
                author="FEDORA reproduction",
                description=description,
                data_format="hdf5",
                **scores,
            )
        final.parent.mkdir(parents=True, exist_ok=True)
        if final.exists():  # overwrite: move the old one aside first, then swap in the new one
            trash = Path(tempfile.mkdtemp(dir=root, prefix=".trash-"))
            os.replace(final, trash / "old")
            try:
                os.replace(staging / dataset_id, final)
            except BaseException:
                os.replace(trash / "old", final)  # keep the old dataset rather than none
                raise
        else:
            os.replace(staging / dataset_id, final)
        for level in range(dataset_id.count("/")):  # Minari's namespace metadata, for `minari list local`
            namespace = "/".join(dataset_id.split("/")[: level + 1])
            marker = root / namespace / "namespace_metadata.json"
            if not marker.exists() and (staging / namespace / "namespace_metadata.json").exists():
                shutil.copy(staging / namespace / "namespace_metadata.json", marker)
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
        shutil.rmtree(staging, ignore_errors=True)
        for trash in root.glob(".trash-*"):
            shutil.rmtree(trash, ignore_errors=True)
    return final


def build_dataset(
    env_id: str,
    level: str,
    transitions: int,
    seed: int = 0,
    num_envs: int = 16,
    action_noise: float | None = None,
    root: str | Path | None = None,
    overwrite: bool = False,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
) -> str:
    """Collect whole episodes (>= ``transitions`` steps) of ``level`` and store them as Minari dataset
    ``fedora/<family>/<level>-v0``; return the dataset id. ``medium-replay`` converts the whole saved buffer."""
    env_id, level = resolve_env_id(env_id), check_level(level)
    dataset_id = dataset_id_for(env_id, level)
    final = _dataset_dir(dataset_id, Path(root) if root else None)
    if final.exists() and not overwrite:  # say so before minutes of collection, not after
        raise DatasetError(f"{final}: dataset '{dataset_id}' already exists (pass overwrite=True / --overwrite)")
    episodes = collect_episodes(env_id, level, transitions, seed, num_envs, action_noise, behaviours_dir, progress)
    _write_built(env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root, overwrite, behaviours_dir)
    return dataset_id


def _write_built(
    env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root, overwrite, behaviours_dir
) -> None:
    try:
        ref_scores = reference_returns(env_id, "v5", behaviours_dir)
    except DatasetError:
        ref_scores = None  # no expert measured yet: the dataset carries no reference scores
    action_noise = level_action_noise(level, action_noise)
    noise = f", Gaussian action noise std {action_noise}" if action_noise else ""
    description = f"FEDORA {level} data for {env_id}: seed {seed}, {num_envs} vector envs{noise}"
    if level == "medium-replay":
        description = f"FEDORA medium-replay data for {env_id}: {medium_replay_path(env_id, behaviours_dir)}"
    write_minari_dataset(dataset_id, episodes, env_id, description, Path(root) if root else None, overwrite, ref_scores)


def _read_minari_metadata(data_dir: Path) -> dict:
    path = data_dir / "metadata.json"
    if not path.is_file():
        raise DatasetError(f"{path}: missing Minari metadata file")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None


def _minari_episodes_to_arrays(episodes, source: str) -> TransitionDataset:
    parts: dict[str, list[np.ndarray]] = {f: [] for f in DATASET_FIELDS}
    for index, episode in enumerate(episodes):
        where = f"{source} episode_{index}"
        try:
            observations = np.asarray(episode["observations"])
            actions, rewards = np.asarray(episode["actions"]), np.asarray(episode["rewards"])
            terminations, truncations = np.asarray(episode["terminations"]), np.asarray(episode["truncations"])
        except KeyError as error:
            raise DatasetError(f"{where}: missing field {error}") from None
        steps = len(rewards)
        if observations.ndim != 2:
            raise DatasetError(
                f"{where}: field 'observations' has shape {observations.shape}; "
                "only flat Box observations are supported"
            )
        if len(observations) != steps + 1:
            raise DatasetError(
                f"{where}: field 'observations' has {len(observations)} rows, expected {steps + 1} (rewards + 1)"
            )
        for name, value in (("actions", actions), ("terminations", terminations), ("truncations", truncations)):
            if len(value) != steps:
                raise DatasetError(f"{where}: field '{name}' has {len(value)} rows but 'rewards' has {steps}")
        parts["observations"].append(observations[:-1])
        parts["next_observations"].append(observations[1:])
        parts["actions"].append(actions.reshape(steps, -1))
        parts["rewards"].append(rewards)
        parts["terminals"].append(terminations)
        parts["timeouts"].append(truncations)
    if not parts["rewards"]:
        raise DatasetError(f"{source}: field 'episodes' is empty; the dataset holds no episode")
    return validate({f: np.concatenate(v) for f, v in parts.items()}, source)


def load_minari(dataset: str | Path) -> TransitionDataset:
    """A Minari dataset by id (under :func:`datasets_root`) or by directory; HDF5 read directly with h5py,
    other storage formats through ``minari.load_dataset``."""
    path = Path(dataset)
    if not (path.is_dir() and (path / "data").is_dir()):
        path = _dataset_dir(str(dataset))
    data_dir = path / "data"
    if not data_dir.is_dir():
        found = (p.parent.parent.relative_to(datasets_root()) for p in datasets_root().glob("**/data/metadata.json"))
        local = sorted(str(p) for p in found if not any(part.startswith(".") for part in p.parts))  # skip staging
        raise DatasetError(
            f"{dataset}: no Minari dataset at {path} (MINARI_DATASETS_PATH={datasets_root()}; "
            f"local datasets: {', '.join(local) or 'none'})"
        )
    metadata = _read_minari_metadata(data_dir)
    data_format = metadata.get("data_format", "hdf5")
    if data_format != "hdf5":
        try:
            import minari
        except ImportError:
            raise DatasetError(
                f"{data_dir / 'metadata.json'}: field 'data_format' is '{data_format}'; "
                "reading it needs the minari package"
            ) from None
        loaded = minari.MinariDataset(str(data_dir))
        return _minari_episodes_to_arrays(
            (
                {k: getattr(e, k) for k in ("observations", "actions", "rewards", "terminations", "truncations")}
                for e in loaded.iterate_episodes()
            ),
            str(data_dir),
        )
    return _load_minari_hdf5(data_dir / "main_data.hdf5")


def _load_minari_hdf5(file_path: Path) -> TransitionDataset:
    import h5py

    if not file_path.is_file():
        raise DatasetError(f"{file_path}: missing Minari data file")
    try:
        with h5py.File(file_path, "r") as file:
            names = sorted((k for k in file.keys() if k.startswith("episode_")), key=lambda k: int(k.split("_")[1]))
            episodes = []
            for name in names:  # h5py's low-level calls: twice as fast as file[name][key][()] for many small episodes
                group = h5py.h5g.open(file.id, name.encode())
                episode = {}
                for key in ("observations", "actions", "rewards", "terminations", "truncations"):
                    if group.links.exists(key.encode()):
                        stored = h5py.h5d.open(group, key.encode())
                        episode[key] = np.empty(stored.shape, dtype=stored.dtype)
                        stored.read(h5py.h5s.ALL, h5py.h5s.ALL, episode[key])
                episodes.append(episode)
    except (OSError, KeyError, ValueError) as error:
        raise DatasetError(f"{file_path}: not a readable HDF5 file ({error})") from None
    return _minari_episodes_to_arrays(episodes, str(file_path))


def load_d4rl_hdf5(path: str | Path) -> TransitionDataset:
    """A D4RL-format HDF5 file. Without ``next_observations``, s' is the following row; rows whose successor is
    unknown (the row flagged ``timeouts`` and an unflagged final row) are dropped, as D4RL's ``qlearning_dataset``
    does, and the row before each dropped one becomes the episode's truncated end. Terminal rows are kept (their
    s' is masked by d = 1 in the TD target)."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such dataset file")
    try:
        with h5py.File(path, "r") as file:
            if any(k.startswith("episode_") for k in file.keys()):
                return _load_minari_hdf5(path)  # a Minari main_data.hdf5 named directly
            arrays = {
                key: file[key][()] for key in DATASET_FIELDS if key in file and isinstance(file[key], h5py.Dataset)
            }
    except OSError as error:
        raise DatasetError(f"{path}: not a readable HDF5 file ({error})") from None
    if "next_observations" in arrays:
        return validate(arrays, str(path))
    for field in ("observations", "actions", "rewards", "terminals", "timeouts"):
        if field not in arrays:
            raise DatasetError(
                f"{path}: missing field '{field}' "
                "(a D4RL file needs observations, actions, rewards, terminals, timeouts)"
            )
    n = len(arrays["rewards"])
    for field in ("observations", "actions", "terminals", "timeouts"):
        if len(arrays[field]) != n:
            raise DatasetError(f"{path}: field '{field}' has {len(arrays[field])} rows but 'rewards' has {n}")
    terminals = np.asarray(arrays["terminals"]).astype(bool)
    timeouts = np.asarray(arrays["timeouts"]).astype(bool)
    successor_unknown = timeouts & ~terminals
    successor_unknown[-1] |= not terminals[-1]
    keep = ~successor_unknown
    next_observations = np.concatenate([arrays["observations"][1:], arrays["observations"][-1:]])
    new_timeouts = np.zeros(n, dtype=bool)
    new_timeouts[:-1] = successor_unknown[1:] & ~terminals[:-1]  # the row before a dropped one ends its episode
    derived = {
        "observations": arrays["observations"][keep],
        "actions": arrays["actions"][keep],
        "rewards": arrays["rewards"][keep],
        "next_observations": next_observations[keep],
        "terminals": terminals[keep],
        "timeouts": new_timeouts[keep],
    }
    return validate(derived, str(path))


def load_source(source: str | Path) -> TransitionDataset:
    """Dispatch on the form: ``*.hdf5`` / ``*.h5`` (D4RL or Minari file), ``*.npz`` (project), else a Minari id
    or dataset directory."""
    text = str(source)
    if text.endswith((".hdf5", ".h5")):
        return load_d4rl_hdf5(text)
    if text.endswith(".npz"):
        return load_npz(text)
    return load_minari(text)


# ----------------------------------------------------------------------------- partitions


def episode_bounds(dataset: TransitionDataset) -> list[tuple[int, int]]:
    """[start, stop) of every episode; a trailing unfinished episode counts as one."""
    ends = np.flatnonzero((dataset.terminals > 0) | (dataset.timeouts > 0)) + 1
    if len(ends) == 0 or ends[-1] != len(dataset):
        ends = np.append(ends, len(dataset))
    starts = np.concatenate(([0], ends[:-1]))
    return list(zip(starts.tolist(), ends.tolist()))


def parse_spec(spec: str | Mapping[str, int]) -> dict[str, int]:
    """``"expert=5,medium=5"``, ``{"expert": 5, "medium": 5}`` or a :data:`PAPER_MIXES` name -> level counts."""
    if isinstance(spec, str):
        if spec in PAPER_MIXES:
            return dict(PAPER_MIXES[spec])
        try:
            spec = {
                level.strip(): int(count)
                for level, count in (part.split("=") for part in spec.split(",") if part.strip())
            }
        except ValueError:
            raise DatasetError(
                f"spec: cannot parse '{spec}' (expected e.g. 'expert=5,medium=5' or one of {', '.join(PAPER_MIXES)})"
            ) from None
    counts = {}
    for level, count in spec.items():
        check_level(level)
        if int(count) < 0:
            raise DatasetError(f"spec: level '{level}' has {count} clients, expected a count >= 0")
        counts[level] = int(count)
    if sum(counts.values()) == 0:
        raise DatasetError("spec: no clients (every level count is 0)")
    return counts


def client_levels(spec: str | Mapping[str, int]) -> list[str]:
    """The level of each client, in client order (levels in the spec's order)."""
    return [level for level, count in parse_spec(spec).items() for _ in range(count)]


def partition(
    datasets_by_level: Mapping[str, TransitionDataset],
    spec: str | Mapping[str, int],
    sizes: int | Sequence[int],
    seed: int = 0,
) -> list[TransitionDataset]:
    """Disjoint client datasets made of whole trajectories: client k of level L gets episodes of L's dataset,
    shuffled with ``seed``, until its size is as close as whole episodes allow to ``sizes[k]`` (at least one
    episode). An unfinished final episode in a source is marked truncated in the client's copy."""
    levels = client_levels(spec)
    sizes = [int(sizes)] * len(levels) if np.isscalar(sizes) else [int(s) for s in sizes]
    if len(sizes) != len(levels):
        raise DatasetError(f"sizes: {len(sizes)} sizes given for {len(levels)} clients")
    if any(s <= 0 for s in sizes):
        raise DatasetError(f"sizes: every client size must be positive, got {sizes}")
    rng = np.random.default_rng(seed)
    queues: dict[str, list[tuple[int, int]]] = {}
    for level in dict.fromkeys(levels):
        if level not in datasets_by_level:
            raise DatasetError(f"datasets_by_level: no dataset for level '{level}' named in the spec")
        bounds = episode_bounds(datasets_by_level[level])
        queues[level] = [bounds[i] for i in rng.permutation(len(bounds))]
    clients = []
    for k, (level, size) in enumerate(zip(levels, sizes)):
        queue, taken, total = queues[level], [], 0
        while total < size:
            if not queue:
                needed = sum(s for lv, s in zip(levels, sizes) if lv == level)
                raise DatasetError(
                    f"level '{level}': dataset has {len(datasets_by_level[level])} transitions, "
                    f"too few for its clients' {needed} (client {k} ran out); build a larger dataset"
                )
            start, stop = queue[0]
            if taken and abs(total + stop - start - size) > abs(total - size):
                break  # this episode would overshoot more than stopping undershoots
            taken.append(queue.pop(0))
            total += stop - start
        source = datasets_by_level[level]
        index = np.concatenate([np.arange(start, stop) for start, stop in taken])
        arrays = {f: getattr(source, f)[index].copy() for f in DATASET_FIELDS}
        ends = np.cumsum([stop - start for start, stop in taken]) - 1
        unfinished = (arrays["terminals"][ends] == 0) & (arrays["timeouts"][ends] == 0)
        arrays["timeouts"][ends[unfinished]] = 1.0
        clients.append(TransitionDataset(**arrays))
    return clients


def write_partition(
    clients: Sequence[TransitionDataset], levels: Sequence[str], out_dir: str | Path, metadata: Mapping | None = None
) -> Path:
    """``client_<k>.npz`` per client + ``manifest.json`` (the only place levels are recorded). Written into a
    staging directory and renamed, so an interrupted write leaves no partition that looks complete."""
    out_dir = Path(out_dir)
    if len(clients) != len(levels):
        raise DatasetError(f"levels: {len(levels)} levels for {len(clients)} clients")
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.staging-"))
    try:
        entries = []
        for k, (client, level) in enumerate(zip(clients, levels)):
            client_file = client_dataset_path(staging, k)  # the name a simulated client looks for
            save_npz(client, client_file)
            returns = client.episode_returns()
            entries.append(
                {
                    "client": k,
                    "index": k,
                    "file": client_file.name,
                    "level": level,
                    "transitions": len(client),
                    "episodes": int(len(returns)),
                    "return_mean": float(returns.mean()),
                }
            )
        write_json(staging / PARTITION_MANIFEST, {**(metadata or {}), "num_clients": len(clients), "clients": entries})
        if out_dir.exists():
            trash = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.trash-"))
            os.replace(out_dir, trash / "old")
            os.replace(staging, out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(staging, out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir


def read_partition_manifest(partition_dir: str | Path) -> dict:
    path = Path(partition_dir) / PARTITION_MANIFEST
    if not path.is_file():
        raise DatasetError(f"{path}: no partition manifest")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DatasetError(f"{path}: not valid JSON ({error})") from None
    if not isinstance(manifest.get("clients"), list):
        raise DatasetError(f"{path}: missing field 'clients'")
    return manifest


def load_partition_client(partition_dir: str | Path, client: int) -> tuple[TransitionDataset, str]:
    """Client ``client``'s dataset and its level (from the manifest) in a :func:`write_partition` directory."""
    manifest = read_partition_manifest(partition_dir)
    entries = {entry.get("client"): entry for entry in manifest["clients"]}
    if client not in entries:
        raise DatasetError(
            f"{Path(partition_dir) / PARTITION_MANIFEST}: field 'clients' has no client {client} "
            f"(clients 0..{manifest['num_clients'] - 1})"
        )
    return load_npz(Path(partition_dir) / entries[client]["file"]), entries[client]["level"]


def client_level(client_file: str | Path) -> str | None:
    """A client's level from its partition's manifest (None when the file is not in a partition)."""
    client_file = Path(client_file)
    manifest_path = client_file.parent / PARTITION_MANIFEST
    if not manifest_path.is_file():
        return None
    for entry in read_partition_manifest(client_file.parent)["clients"]:
        if entry.get("file") == client_file.name:
            return entry.get("level")
    return None


def build_partition(
    env_id: str,
    spec: str | Mapping[str, int],
    sizes: int | Sequence[int],
    out_dir: str | Path,
    seed: int = 0,
    root: str | Path | None = None,
    num_envs: int = 16,
    action_noise: float | None = None,
    behaviours_dir: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Load (building when missing or too small) each level's Minari dataset, partition, write the partition."""
    env_id, counts = resolve_env_id(env_id), parse_spec(spec)
    levels = client_levels(counts)
    size_list = [int(sizes)] * len(levels) if np.isscalar(sizes) else [int(s) for s in sizes]
    if len(size_list) != len(levels):
        raise DatasetError(f"sizes: {len(size_list)} sizes given for {len(levels)} clients")
    root_path = Path(root) if root else datasets_root()
    datasets_by_level, sources = {}, {}
    for level in counts:
        needed = sum(s for lv, s in zip(levels, size_list) if lv == level)
        dataset_id = dataset_id_for(env_id, level)
        present = (root_path / dataset_id / "data" / "metadata.json").is_file()
        dataset = load_minari(root_path / dataset_id) if present else None
        slack = counts[level] * 500  # whole episodes: each client may overshoot its size by up to half an episode
        too_small = dataset is not None and len(dataset) < needed + slack and level != "medium-replay"
        if dataset is None or too_small:  # medium-replay is the whole saved buffer, whatever its size
            episodes = collect_episodes(
                env_id, level, needed + slack, seed, num_envs, action_noise, behaviours_dir, progress
            )
            _write_built(
                env_id, level, dataset_id, episodes, seed, num_envs, action_noise, root_path, too_small, behaviours_dir
            )
            dataset = _minari_episodes_to_arrays(episodes, dataset_id)  # what was just written, without re-reading it
        datasets_by_level[level] = dataset
        description = _read_minari_metadata(root_path / dataset_id / "data").get("description")
        sources[level] = {"dataset_id": dataset_id, "description": description, "transitions": len(dataset)}
    clients = partition(datasets_by_level, counts, size_list, seed)
    metadata = {
        "env_id": env_id,
        "spec": counts,
        "sizes": size_list,
        "seed": seed,
        "sources": sources,
        "datasets_root": str(root_path),
    }
    return write_partition(clients, levels, out_dir, metadata)


# ----------------------------------------------------------------------------- inspect


def summarize(dataset: TransitionDataset) -> dict:
    returns = dataset.episode_returns()
    return {
        "episodes": int(len(returns)),
        "transitions": len(dataset),
        "return_mean": float(returns.mean()),
        "return_min": float(returns.min()),
        "return_max": float(returns.max()),
        "obs_dim": dataset.obs_dim,
        "action_dim": dataset.action_dim,
        "terminals": int((dataset.terminals > 0).sum()),
        "timeouts": int((dataset.timeouts > 0).sum()),
    }


def _format_summary(name: str, summary: dict, level: str | None) -> str:
    return (
        f"{name}: level {level or 'unknown'}, {summary['episodes']} episodes, {summary['transitions']} transitions, "
        f"return mean {summary['return_mean']:.1f} (min {summary['return_min']:.1f}, max {summary['return_max']:.1f}), "
        f"obs dim {summary['obs_dim']}, action dim {summary['action_dim']}, "
        f"{summary['terminals']} terminations, {summary['timeouts']} truncations"
    )


def inspect_source(source: str | Path) -> str:
    """A human-readable summary of a source; a partition directory lists every client with its level."""
    path = Path(source)
    if path.is_dir() and (path / PARTITION_MANIFEST).is_file():
        manifest = read_partition_manifest(path)
        lines = [
            f"{path}: partition of {manifest.get('env_id', '?')}, {manifest['num_clients']} clients, "
            f"spec {manifest.get('spec')}"
        ]
        for entry in manifest["clients"]:
            lines.append(
                "  " + _format_summary(entry["file"], summarize(load_npz(path / entry["file"])), entry.get("level"))
            )
        return "\n".join(lines)
    level = client_level(path) if str(source).endswith(".npz") else None
    if level is None:
        level = level_from_name(str(source))
    return _format_summary(str(source), summarize(load_source(source)), level)


def level_from_name(source: str) -> str | None:
    """The level a dataset's name states: ``fedora/hopper/expert-v0``, ``hopper-medium-replay-v2.hdf5`` ..."""
    name = re.sub(r"\.(hdf5|h5)$", "", source.rstrip("/").split("/")[-1])
    name = re.sub(r"-v\d+$", "", name)
    name = re.sub(r"^(" + "|".join(ENV_FAMILIES.values()) + r")-", "", name.lower())
    return name if name in LEVELS else None
