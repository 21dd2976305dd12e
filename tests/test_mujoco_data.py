"""Offline MuJoCo datasets: loaders for every source format, partitions, normalized scores, bad input, atomic
builds, deterministic builds. Tiny sizes; every file is written by the test itself."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from common.data import partitions
from common.data.formats import episodes_to_dataset as minari_episodes_to_dataset
from common.data.formats import load_source, write_minari_dataset
from common.data.inspect import inspect_source as inspect_any_source
from common.data.inspect import level_from_name as level_from_any_name
from common.data.partitions import (
    client_level,
    episode_bounds,
    load_partition_client,
    partition_episodes,
    read_partition_manifest,
    write_partition,
)
from common.data.provenance import simulator_versions
from common.data.transitions import (
    DATASET_FIELDS,
    DatasetError,
    TransitionDataset,
    load_npz,
    save_npz,
)
from common.tasks import get_task
from common.tasks.mujoco.levels import (
    PAPER_MIXES,
    build_dataset,
    build_partition,
    client_levels,
    collect_episodes,
    level_provenance,
    parse_spec,
    replay_to_transitions,
)
from common.tasks.mujoco.policies import (
    BEHAVIOURS_DIR,
    D4RL_REFERENCE_RETURNS,
    ENV_FAMILIES,
    LEVELS,
    build_actor_mlp,
    committed_file,
    load_behaviour_policy,
    normalized_score,
)
from fedora_server.cli import main as fedora_main


def partition(datasets_by_level, spec, sizes, seed):
    """The MuJoCo spec's client levels cut from ``datasets_by_level``."""
    return partition_episodes(datasets_by_level, client_levels(spec), sizes, seed)


def inspect_source(source):
    return inspect_any_source(source, LEVELS)


def level_from_name(name):
    return level_from_any_name(name, LEVELS)


pytestmark = pytest.mark.usefixtures("minari_root")  # every test builds under a Minari root of its own (conftest)
OBS_DIM, ACT_DIM = 11, 3  # Hopper-v5's


def synthetic_episodes(lengths, seed=0, terminal_every=2, obs_offset=0.0) -> list[dict[str, np.ndarray]]:
    """Episodes in Minari's layout; observation column 0 counts rows globally, so every row is unique."""
    rng = np.random.default_rng(seed)
    episodes, row = [], 0
    for index, length in enumerate(lengths):
        observations = rng.standard_normal((length + 1, OBS_DIM))
        observations[:, 0] = obs_offset + row + np.arange(length + 1)
        terminated = index % terminal_every == 0
        episodes.append(
            {
                "observations": observations,
                "actions": rng.uniform(-1, 1, (length, ACT_DIM)).astype(np.float32),
                "rewards": rng.standard_normal(length),
                "terminations": np.arange(length) == length - 1 if terminated else np.zeros(length, dtype=bool),
                "truncations": np.zeros(length, dtype=bool) if terminated else np.arange(length) == length - 1,
            }
        )
        row += length + 1
    return episodes


def episodes_to_dataset(episodes) -> TransitionDataset:
    return minari_episodes_to_dataset(episodes, "test")


def dataset_from_lengths(lengths, seed=0, obs_offset=0.0) -> TransitionDataset:
    return episodes_to_dataset(synthetic_episodes(lengths, seed, obs_offset=obs_offset))


def d4rl_arrays(n=50, seed=0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    observations = rng.standard_normal((n, OBS_DIM)).astype(np.float32)
    terminals = np.zeros(n, dtype=bool)
    timeouts = np.zeros(n, dtype=bool)
    terminals[9] = True  # episode 0: rows 0..9, terminated
    timeouts[29] = True  # episode 1: rows 10..29, truncated
    # episode 2: rows 30..49, unfinished at the end of the file
    return {
        "observations": observations,
        "actions": rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
        "rewards": rng.standard_normal(n).astype(np.float32),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def write_hdf5(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    with h5py.File(path, "w") as file:
        for key, value in arrays.items():
            file.create_dataset(key, data=value)
    return path


def assert_same(a: TransitionDataset, b: TransitionDataset) -> None:
    for field in DATASET_FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


# ----------------------------------------------------------------------------- loaders, one per format


def test_load_npz_source(tmp_path):
    dataset = dataset_from_lengths([5, 7])
    save_npz(dataset, tmp_path / "d.npz")
    assert_same(load_source(str(tmp_path / "d.npz")), dataset)


def test_load_d4rl_hdf5_with_next_observations(tmp_path):
    arrays = d4rl_arrays()
    arrays["next_observations"] = np.roll(arrays["observations"], -1, axis=0)
    for suffix in ("hdf5", "h5"):
        loaded = load_source(str(write_hdf5(tmp_path / f"d.{suffix}", arrays)))
        assert len(loaded) == 50
        np.testing.assert_array_equal(loaded.next_observations, arrays["next_observations"])
        np.testing.assert_array_equal(loaded.terminals, arrays["terminals"].astype(np.float32))


def test_load_d4rl_hdf5_derives_next_observations(tmp_path):
    arrays = d4rl_arrays()
    loaded = load_source(str(write_hdf5(tmp_path / "d.hdf5", arrays)))
    # dropped: row 29 (timeout: successor unknown) and row 49 (unfinished end of file); terminal row 9 is kept
    kept = np.array([i for i in range(50) if i not in (29, 49)])
    assert len(loaded) == len(kept)
    np.testing.assert_array_equal(loaded.observations, arrays["observations"][kept])
    np.testing.assert_array_equal(loaded.next_observations, arrays["observations"][kept + 1])
    assert np.flatnonzero(loaded.terminals).tolist() == [9]
    # the rows before the dropped ones now end their (truncated) episodes
    assert np.flatnonzero(loaded.timeouts).tolist() == [list(kept).index(28), list(kept).index(48)]
    assert [stop - start for start, stop in episode_bounds(loaded)] == [10, 19, 19]


def test_load_minari_id_and_directory(minari_root):
    episodes = synthetic_episodes([4, 6, 3])
    write_minari_dataset("fedora/hopper/random-v0", episodes, "Hopper-v5", "test data")
    loaded = load_source("fedora/hopper/random-v0")
    assert_same(loaded, episodes_to_dataset(episodes))
    assert len(loaded) == 13 and loaded.terminals.sum() == 2 and loaded.timeouts.sum() == 1
    assert_same(load_source(str(minari_root / "fedora/hopper/random-v0")), loaded)
    assert_same(load_source(str(minari_root / "fedora/hopper/random-v0/data/main_data.hdf5")), loaded)


def test_minari_package_reads_our_dataset():
    minari = pytest.importorskip("minari")
    episodes = synthetic_episodes([4, 6])
    write_minari_dataset("fedora/hopper/random-v0", episodes, "Hopper-v5", "test data")
    dataset = minari.load_dataset("fedora/hopper/random-v0")
    assert dataset.total_episodes == 2 and dataset.total_steps == 10
    first = next(iter(dataset.iterate_episodes()))
    np.testing.assert_array_equal(first.observations, episodes[0]["observations"])
    np.testing.assert_array_equal(first.truncations, episodes[0]["truncations"])


# ----------------------------------------------------------------------------- partitions


def test_partition_disjoint_whole_trajectories_and_sizes():
    rng = np.random.default_rng(1)
    lengths = rng.integers(5, 40, size=200).tolist()
    source = dataset_from_lengths(lengths)
    source_episodes = {tuple(source.observations[start:stop, 0]) for start, stop in episode_bounds(source)}
    clients = partition({"medium": source}, {"medium": 6}, 300, seed=3)
    assert len(clients) == 6
    seen = set()
    for client in clients:
        assert abs(len(client) - 300) <= max(lengths) // 2 + 1
        rows = set(client.observations[:, 0].tolist())
        assert not rows & seen, "clients share a transition"
        seen |= rows
        for start, stop in episode_bounds(client):
            assert tuple(client.observations[start:stop, 0]) in source_episodes, "not a whole source trajectory"
    # variable sizes
    variable = partition({"medium": source}, {"medium": 3}, [100, 400, 250], seed=3)
    for client, size in zip(variable, [100, 400, 250]):
        assert abs(len(client) - size) <= max(lengths) // 2 + 1
    # the same seed gives the same partition, another seed another one
    assert_same(partition({"medium": source}, {"medium": 6}, 300, seed=3)[2], clients[2])
    assert not np.array_equal(
        partition({"medium": source}, {"medium": 6}, 300, seed=4)[0].observations[:, 0], clients[0].observations[:, 0]
    )


def test_partition_marks_unfinished_final_episode_as_truncated():
    episodes = synthetic_episodes([5, 5])
    episodes[1]["truncations"][:] = False  # the source's final episode never ends (a replay buffer's tail)
    source = episodes_to_dataset(episodes)
    (client,) = partition({"medium-replay": source}, {"medium-replay": 1}, 10, seed=0)
    assert [stop - start for start, stop in episode_bounds(client)] == [5, 5]
    assert client.terminals.sum() + client.timeouts.sum() == 2


@pytest.mark.parametrize("mix", sorted(PAPER_MIXES))
def test_paper_mixes(mix):
    counts = PAPER_MIXES[mix]
    sources = {
        level: dataset_from_lengths([10] * (counts[level] * 5 + 1), seed=i, obs_offset=1e6 * i)
        for i, level in enumerate(counts)
    }
    clients = partition(sources, mix, 50, seed=0)
    assert len(clients) == sum(counts.values())
    assert all(len(c) == 50 for c in clients)
    levels = client_levels(mix)
    assert {level: levels.count(level) for level in counts} == counts
    for client, level in zip(clients, levels):  # each client's rows come from its own level's source
        assert np.isin(client.observations[:, 0], sources[level].observations[:, 0]).all()


def test_spec_forms():
    assert parse_spec("expert=5,medium=5") == {"expert": 5, "medium": 5}
    assert parse_spec({"expert": 25, "random": 25}) == PAPER_MIXES["expert25-random25"]
    assert client_levels("expert12-medium12-random14-medium-replay12").count("random") == 14
    with pytest.raises(DatasetError, match="level: unknown level 'expertt'"):
        parse_spec("expertt=5")
    with pytest.raises(DatasetError, match="spec: cannot parse"):
        parse_spec("expert:5")


def test_partition_too_little_data():
    with pytest.raises(DatasetError, match="level 'expert'.*too few"):
        partition({"expert": dataset_from_lengths([10] * 3)}, {"expert": 2}, 20, seed=0)
    with pytest.raises(DatasetError, match="sizes: 3 sizes given for 2 clients"):
        partition({"expert": dataset_from_lengths([10] * 3)}, {"expert": 2}, [5, 5, 5], seed=0)


def test_write_partition_manifest_alone_records_levels(tmp_path, capsys):
    sources = {"expert": dataset_from_lengths([10] * 4), "medium": dataset_from_lengths([10] * 4, obs_offset=1e6)}
    spec = {"expert": 2, "medium": 1}
    clients = partition(sources, spec, 20, seed=0)
    out = write_partition(clients, client_levels(spec), tmp_path / "part", {"env_id": "Hopper-v5", "spec": spec})
    manifest = read_partition_manifest(out)
    assert [c["level"] for c in manifest["clients"]] == ["expert", "expert", "medium"]
    for k, client in enumerate(clients):
        with np.load(out / f"client_{k:03d}.npz") as archive:
            assert sorted(archive.files) == sorted(DATASET_FIELDS)  # no level inside the client file
        assert_same(load_npz(out / f"client_{k:03d}.npz"), client)
    assert client_level(out / "client_002.npz") == "medium"
    dataset, level = load_partition_client(out, 1)
    assert level == "expert" and len(dataset) == len(clients[1])
    with pytest.raises(DatasetError, match="manifest.json: field 'clients' has no client 3"):
        load_partition_client(out, 3)
    assert "level medium" in inspect_source(str(out / "client_002.npz"))
    assert inspect_source(str(out)).count("level expert") == 2


# ----------------------------------------------------------------------------- normalized score


def test_level_from_name():
    assert level_from_name("fedora/hopper/medium-replay-v0") == "medium-replay"
    assert level_from_name("/data/hopper-medium-replay-v2.hdf5") == "medium-replay"
    assert level_from_name("walker2d-expert-v2.h5") == "expert"
    assert level_from_name("mine.npz") is None


def test_normalized_score_d4rl_references():
    random_return, expert_return = D4RL_REFERENCE_RETURNS["hopper"]
    assert normalized_score("hopper-medium-v2", random_return, reference="d4rl") == pytest.approx(0.0)
    assert normalized_score("Hopper-v5", expert_return, reference="d4rl") == pytest.approx(100.0)
    assert normalized_score("walker2d", [1.629008, 4592.3], reference="d4rl") == pytest.approx([0.0, 100.0])
    assert normalized_score("halfcheetah", (12135.0 - 280.178953) / 2, reference="d4rl") == pytest.approx(50.0)


def test_normalized_score_v5_from_manifests(tmp_path):
    here = simulator_versions()
    (tmp_path / "Hopper-v5").mkdir()
    (tmp_path / "Hopper-v5" / "random.json").write_text(json.dumps({"return_mean": 20.0, "measured_with": here}))
    with pytest.raises(DatasetError, match="expert.json"):
        normalized_score("Hopper-v5", 100.0, behaviours_dir=tmp_path)
    (tmp_path / "Hopper-v5" / "expert.json").write_text(json.dumps({"return_mean": 3020.0, "measured_with": here}))
    assert normalized_score("Hopper-v5", 1520.0, behaviours_dir=tmp_path) == pytest.approx(50.0)
    # references measured on another simulator are refused, in one line naming the manifest
    other = {**here, "mujoco": "3.0.0"}
    (tmp_path / "Hopper-v5" / "expert.json").write_text(json.dumps({"return_mean": 3020.0, "measured_with": other}))
    with pytest.raises(DatasetError, match=r"expert.json: measured with \{'gymnasium': '.*', 'mujoco': '3.0.0'\}"):
        normalized_score("Hopper-v5", 1520.0, behaviours_dir=tmp_path)


def test_normalized_score_bad_names():
    with pytest.raises(DatasetError, match="env_id: unknown environment 'Ant-v5'"):
        normalized_score("Ant-v5", 1.0, reference="d4rl")
    with pytest.raises(DatasetError, match="reference: unknown reference 'v4'"):
        normalized_score("Hopper-v5", 1.0, reference="v4")


def test_committed_random_manifests_exist():
    for env_id in ENV_FAMILIES:
        manifest = json.loads((BEHAVIOURS_DIR / env_id / "random.json").read_text())
        assert manifest["eval_episodes"] >= 10 and np.isfinite(manifest["return_mean"])


def test_committed_hopper_policies_meet_their_levels():
    expert = json.loads((BEHAVIOURS_DIR / "Hopper-v5/expert.json").read_text())
    medium = json.loads((BEHAVIOURS_DIR / "Hopper-v5/medium.json").read_text())
    replay = json.loads((BEHAVIOURS_DIR / "Hopper-v5/medium-replay.json").read_text())
    assert expert["eval_episodes"] >= 20 and expert["return_mean"] >= 3200  # D4RL's level (its reference: 3234)
    assert 0.25 <= medium["return_mean"] / expert["return_mean"] <= 0.45  # "about one third"
    assert medium["env_steps"] < expert["env_steps"] and medium["command"] == expert["command"]
    assert replay["env_steps"] == medium["env_steps"] and replay["command"] == medium["command"]
    assert all((BEHAVIOURS_DIR / "Hopper-v5/medium-replay" / name).is_file() for name in replay["snapshots"])


def test_action_noise_defaults_per_level():
    def first_actions(level, **noise):
        episodes = collect_episodes("Hopper-v5", level, 40, seed=3, num_envs=2, progress=False, **noise)
        return np.concatenate([e["actions"] for e in episodes])

    np.testing.assert_array_equal(first_actions("expert"), first_actions("expert", action_noise=0.03))
    np.testing.assert_array_equal(first_actions("medium"), first_actions("medium", action_noise=0.05))
    assert not np.array_equal(first_actions("medium"), first_actions("medium", action_noise=0.0))


def test_halfcheetahs_expert_defaults_to_wider_noise_and_its_key_says_so():
    def key_noise(env_id, level, **noise):
        return level_provenance(env_id, level, **noise)["action_noise"]

    assert key_noise("HalfCheetah-v5", "expert") == 0.1 and key_noise("HalfCheetah-v5", "medium") == 0.05
    assert key_noise("Hopper-v5", "expert") == key_noise("Walker2d-v5", "expert") == 0.03
    assert key_noise("HalfCheetah-v5", "expert", action_noise=0.03) == 0.03


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("name", ["d.hdf5", "d.npz"])
def test_corrupt_file(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"not a dataset at all" * 10)
    with pytest.raises(DatasetError, match=str(path)):
        load_source(str(path))


def test_truncated_hdf5(tmp_path):
    arrays = d4rl_arrays(n=2000)
    path = write_hdf5(tmp_path / "d.hdf5", arrays)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetError, match=f"{path}.*not a readable HDF5"):
        load_source(str(path))


def test_truncated_npz(tmp_path):
    path = tmp_path / "d.npz"
    save_npz(dataset_from_lengths([50, 50]), path)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DatasetError, match=str(path)):
        load_source(str(path))


def test_missing_key(tmp_path):
    arrays = d4rl_arrays()
    del arrays["timeouts"]
    path = write_hdf5(tmp_path / "d.hdf5", arrays)
    with pytest.raises(DatasetError, match=f"{path}: missing field 'timeouts'"):
        load_source(str(path))


def test_mismatched_lengths(tmp_path):
    arrays = d4rl_arrays()
    arrays["actions"] = arrays["actions"][:-3]
    path = write_hdf5(tmp_path / "d.hdf5", arrays)
    with pytest.raises(DatasetError, match=f"{path}: field 'actions' has 47 rows but 'rewards' has 50"):
        load_source(str(path))
    arrays = d4rl_arrays()
    arrays["next_observations"] = arrays["observations"][:-1]
    path = write_hdf5(tmp_path / "e.hdf5", arrays)
    with pytest.raises(DatasetError, match=f"{path}: field 'next_observations' has 49 rows"):
        load_source(str(path))


def test_nan_values(tmp_path):
    arrays = d4rl_arrays()
    arrays["rewards"][7] = np.nan
    path = write_hdf5(tmp_path / "d.hdf5", arrays)
    with pytest.raises(DatasetError, match=f"{path}: field 'rewards' contains NaN"):
        load_source(str(path))


def test_bad_minari_dataset(minari_root):
    with pytest.raises(DatasetError, match="fedora/hopper/expert-v0: no Minari dataset"):
        load_source("fedora/hopper/expert-v0")
    episodes = synthetic_episodes([4, 6])
    episodes[1]["observations"] = episodes[1]["observations"][:-1]  # one observation short
    write_minari_dataset("fedora/hopper/random-v0", episodes, "Hopper-v5", "test")
    with pytest.raises(DatasetError, match="main_data.hdf5 episode_1: field 'observations' has 6 rows, expected 7"):
        load_source("fedora/hopper/random-v0")
    metadata = minari_root / "fedora/hopper/random-v0/data/metadata.json"
    metadata.write_text("{ truncated")
    with pytest.raises(DatasetError, match=f"{metadata}: not valid JSON"):
        load_source("fedora/hopper/random-v0")


def test_unknown_env_or_level(tmp_path):
    with pytest.raises(DatasetError, match="env_id: unknown environment 'Humanoid-v5'"):
        build_dataset("Humanoid-v5", "random", 10, root=tmp_path)
    with pytest.raises(DatasetError, match="level: unknown level 'novice'"):
        build_dataset("Hopper-v5", "novice", 10, root=tmp_path)
    with pytest.raises(DatasetError, match="level: unknown level 'novice'"):
        load_behaviour_policy("Hopper-v5", "novice")


def test_missing_or_corrupt_behaviour_policy(tmp_path):
    with pytest.raises(DatasetError, match=f"{tmp_path / 'Hopper-v5' / 'expert.pt'}: no behaviour policy"):
        load_behaviour_policy("Hopper-v5", "expert", behaviours_dir=tmp_path)
    (tmp_path / "Hopper-v5").mkdir()
    (tmp_path / "Hopper-v5" / "expert.pt").write_bytes(b"garbage")
    with pytest.raises(DatasetError, match="expert.pt: not a readable behaviour actor"):
        load_behaviour_policy("Hopper-v5", "expert", behaviours_dir=tmp_path)


# ----------------------------------------------------------------------------- atomic builds


def test_interrupted_minari_build_leaves_nothing(minari_root, monkeypatch):
    from minari.dataset._storages.hdf5_storage import HDF5Storage

    original = HDF5Storage.update_episodes

    def crash_half_way(self, episodes):
        episodes = list(episodes)
        original(self, episodes[: len(episodes) // 2])
        raise KeyboardInterrupt

    write_minari_dataset("fedora/hopper/medium-v0", synthetic_episodes([4, 4]), "Hopper-v5", "old")
    monkeypatch.setattr(HDF5Storage, "update_episodes", crash_half_way)
    for dataset_id, overwrite in (("fedora/hopper/random-v0", False), ("fedora/hopper/medium-v0", True)):
        with pytest.raises(KeyboardInterrupt):
            write_minari_dataset(dataset_id, synthetic_episodes([5] * 6), "Hopper-v5", "new", overwrite=overwrite)
    with pytest.raises(DatasetError, match="no Minari dataset"):
        load_source("fedora/hopper/random-v0")
    assert len(load_source("fedora/hopper/medium-v0")) == 8  # the previous dataset is untouched
    assert not list(minari_root.glob(".staging-*")) and not list(minari_root.glob(".trash-*"))


def test_interrupted_partition_write_leaves_nothing(tmp_path, monkeypatch):
    clients = [dataset_from_lengths([5]), dataset_from_lengths([5])]
    calls = []

    def crash_on_second(dataset, path):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        save_npz(dataset, path)

    monkeypatch.setattr(partitions, "save_npz", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        write_partition(clients, ["expert", "expert"], tmp_path / "part")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- real builds (Hopper-v5, tiny)


def test_deterministic_random_build(tmp_path):
    first = build_partition(
        "Hopper-v5", {"random": 2}, 200, tmp_path / "a", seed=7, root=tmp_path / "ra", progress=False
    )
    second = build_partition(
        "Hopper-v5", {"random": 2}, 200, tmp_path / "b", seed=7, root=tmp_path / "rb", progress=False
    )
    other = build_partition(
        "Hopper-v5", {"random": 2}, 200, tmp_path / "c", seed=8, root=tmp_path / "rc", progress=False
    )
    for k in range(2):
        a, b = load_npz(first / f"client_{k:03d}.npz"), load_npz(second / f"client_{k:03d}.npz")
        assert_same(a, b)
        assert abs(len(a) - 200) <= 50 and a.obs_dim == 11 and a.action_dim == 3
        assert not np.array_equal(a.observations[:5], load_npz(other / f"client_{k:03d}.npz").observations[:5])
    assert_same(
        load_source(str(tmp_path / "ra/fedora/hopper/seed-7/random-v0")),
        load_source(str(tmp_path / "rb/fedora/hopper/seed-7/random-v0")),
    )
    built = load_source(str(tmp_path / "ra/fedora/hopper/seed-7/random-v0"))
    # whole episodes with true terminations (Hopper falls), s' of one row is s of the next within an episode
    assert built.terminals[-1] == 1 or built.timeouts[-1] == 1
    inner = (built.terminals[:-1] == 0) & (built.timeouts[:-1] == 0)
    np.testing.assert_array_equal(built.next_observations[:-1][inner], built.observations[1:][inner])
    source = read_partition_manifest(first)["sources"]["random"]
    assert source["dataset_id"] == "fedora/hopper/seed-7/random-v0" and "seed 7" in source["description"]


def test_actor_policy_loads_without_stable_baselines3(tmp_path):
    net = build_actor_mlp(OBS_DIM, ACT_DIM, [8, 8])
    payload = {
        "format": "fedora-behaviour-actor-v1",
        "env_id": "Hopper-v5",
        "obs_dim": OBS_DIM,
        "action_dim": ACT_DIM,
        "hidden_sizes": [8, 8],
        "action_low": [-1.0] * 3,
        "action_high": [1.0] * 3,
        "state_dict": net.state_dict(),
        "num_timesteps": 0,
    }
    (tmp_path / "Hopper-v5").mkdir()
    torch.save(payload, tmp_path / "Hopper-v5" / "medium.pt")
    code = (
        "import sys; sys.modules['stable_baselines3'] = None\n"
        "import numpy as np\n"
        "from common.tasks.mujoco.policies import load_behaviour_policy\n"
        f"act = load_behaviour_policy('Hopper-v5', 'medium', behaviours_dir={str(tmp_path)!r})\n"
        "a = act(np.zeros((4, 11), dtype=np.float32)); assert a.shape == (4, 3) and np.abs(a).max() <= 1\n"
        "r = load_behaviour_policy('Hopper-v5', 'random', seed=1)(np.zeros((5, 11)))\n"
        "assert r.shape == (5, 3) and np.abs(r).max() <= 1\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=tmp_path, check=True)


def test_replay_rows_to_d4rl_fields():
    n = 12
    dones = np.zeros(n, dtype=np.float32)
    timeouts = np.zeros(n, dtype=np.float32)
    dones[3] = 1.0  # terminated
    dones[7] = timeouts[7] = 1.0  # truncated
    rows = replay_to_transitions(
        {
            "dones": dones,
            "timeouts": timeouts,
            "observations": np.zeros((n, OBS_DIM)),
            "next_observations": np.zeros((n, OBS_DIM)),
            "actions": np.zeros((n, 3)),
            "rewards": np.zeros(n),
        }
    )
    assert rows["terminals"].tolist() == [0, 0, 0, 1] + [0] * 8 and rows["timeouts"].tolist() == [0] * 7 + [1] + [0] * 4


def test_cli_inspect_and_errors(tmp_path, capsys):
    save_npz(dataset_from_lengths([5, 7]), tmp_path / "d.npz")
    assert fedora_main(["data", "inspect", str(tmp_path / "d.npz")]) == 0
    out = capsys.readouterr().out
    assert "2 episodes, 12 transitions" in out and "obs dim 11, action dim 3" in out
    assert fedora_main(["data", "inspect", str(tmp_path / "missing.npz")]) == 2
    assert "missing.npz: no such dataset file" in capsys.readouterr().err


def test_data_commands_nest_under_data():
    from fedora_server.cli import build_parser

    parser = build_parser()
    args = parser.parse_args(
        ["data", "build", "Hopper-v5", "--spec", "expert=5,medium=5", "--size", "5000", "--out", "p"]
    )
    assert args.command == "data" and args.data_command == "build" and callable(args.handler)
    assert parser.parse_args(["data", "inspect", "x.npz"]).source == "x.npz"


def test_cli_build_in_a_subprocess_then_inspect(tmp_path, capsys):
    out, minari = str(tmp_path / "part"), str(tmp_path / "minari")
    command = ["build", "Hopper-v5", "--spec", "random=2", "--size", "100", "--out", out, "--datasets-dir", minari]
    subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "data", *command, "--no-progress"], cwd=tmp_path, check=True
    )
    assert read_partition_manifest(tmp_path / "part")["spec"] == {"random": 2}
    assert fedora_main(["data", "inspect", str(tmp_path / "part" / "client_000.npz")]) == 0
    shown = capsys.readouterr().out
    assert "level random" in shown and "obs dim 11, action dim 3" in shown


def test_the_pinned_simulator_is_the_one_the_committed_references_were_measured_with():
    import gymnasium
    import mujoco

    for manifest_path in BEHAVIOURS_DIR.glob("*/*.json"):
        measured = json.loads(manifest_path.read_text()).get("measured_with") or {}
        if "mujoco" in measured:
            assert (measured["mujoco"], measured["gymnasium"]) == (mujoco.__version__, gymnasium.__version__), (
                manifest_path
            )


@pytest.mark.parametrize("env_id", ["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5"])
def test_a_mujoco_tasks_behaviour_returns_are_its_committed_manifests(env_id):
    task = get_task(ENV_FAMILIES[env_id])
    levels = ["medium", "expert", "medium-replay", "random"]
    returns = task.behaviour_returns(Path("unused"), levels)
    assert list(returns) == levels
    for level in levels:
        assert returns[level] == json.loads(committed_file(env_id, level, ".json").read_text())["return_mean"]
    assert (returns["random"], returns["expert"]) == task.reference_returns(Path("unused"))
