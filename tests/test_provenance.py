"""Caches keyed by what made them: level datasets, partitions and reference returns are rebuilt (or refused with
one line naming the difference) when their key changes; partitions from D4RL / Minari files on disk
(`fedora data build --from`); `fedora behaviours` for the MuJoCo tasks. Every file is written by the test."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from common.data.formats import load_source, write_minari_dataset
from common.data.partitions import load_partition_client, read_partition_manifest
from common.data.provenance import describe_difference, read_provenance, simulator_versions
from common.data.transitions import DatasetError
from common.runs.config import load_config
from common.runs.datasets import ensure_partition
from common.tasks import get_task
from common.tasks.mujoco import levels, policies
from common.tasks.mujoco.levels import build_dataset, build_partition, level_provenance, partition_provenance
from common.tasks.mujoco.policies import build_actor_mlp
from fedora_server.cli import main as fedora_main

pytestmark = pytest.mark.usefixtures("minari_root")  # every test builds under a Minari root of its own (conftest)
OBS_DIM, ACT_DIM = 11, 3  # Hopper-v5's


def test_difference_names_each_changed_field():
    key = {"level": "expert", "behaviour": {"sha256": "a" * 64}, "action_noise": 0.03, "sizes": (1, 2)}
    assert describe_difference(json.loads(json.dumps(key)), key) is None  # tuples stored as lists are the same
    stale = {**key, "behaviour": {"sha256": "b" * 64}, "action_noise": 0.0}
    line = describe_difference(stale, key)
    assert line.startswith("action_noise 0.0 cached, 0.03 wanted; behaviour.sha256 'bbbbbbbbbbbbbbbbbbb")
    assert "\n" not in line
    assert describe_difference({**key, "extra": 1}, key) == "extra 1 cached, (none) wanted"
    assert "records no provenance" in describe_difference(None, key)


def write_actor(behaviours_dir: Path, level: str, seed: int) -> None:
    torch.manual_seed(seed)
    net = build_actor_mlp(OBS_DIM, ACT_DIM, [8, 8])
    (behaviours_dir / "Hopper-v5").mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "format": "fedora-behaviour-actor-v1",
            "env_id": "Hopper-v5",
            "obs_dim": OBS_DIM,
            "action_dim": ACT_DIM,
            "hidden_sizes": [8, 8],
            "action_low": [-1.0] * 3,
            "action_high": [1.0] * 3,
            "state_dict": net.state_dict(),
            "num_timesteps": 0,
        },
        behaviours_dir / "Hopper-v5" / f"{level}.pt",
    )


def test_a_level_dataset_is_keyed_by_its_policy_file_and_rebuilt_when_it_changes(tmp_path, minari_root, capsys):
    behaviours = tmp_path / "behaviours"
    write_actor(behaviours, "medium", seed=0)
    options = {"behaviours_dir": behaviours, "progress": False}
    first = build_partition("Hopper-v5", "medium=1", 100, tmp_path / "p1", **options)
    key = read_provenance(minari_root / "fedora/hopper/medium-v0")
    assert key == json.loads(json.dumps(level_provenance("Hopper-v5", "medium", behaviours_dir=behaviours)))
    assert key["action_noise"] == 0.05 and key["versions"] == simulator_versions()
    assert len(key["behaviour"]["sha256"]) == 64
    assert read_partition_manifest(first)["provenance"] == json.loads(
        json.dumps(partition_provenance("Hopper-v5", "medium=1", 100, behaviours_dir=behaviours))
    )
    assert capsys.readouterr().err == ""

    write_actor(behaviours, "medium", seed=1)  # another policy under the same name: the cache is stale
    build_partition("Hopper-v5", "medium=1", 100, tmp_path / "p2", **options)
    assert "medium-v0: rebuilding, the cached dataset is stale: behaviour.sha256" in capsys.readouterr().err
    assert read_provenance(minari_root / "fedora/hopper/medium-v0")["behaviour"]["sha256"] != key["behaviour"]["sha256"]
    first_client, second_client = load_partition_client(first, 0)[0], load_partition_client(tmp_path / "p2", 0)[0]
    assert not np.array_equal(first_client.actions[:10], second_client.actions[:10])

    # asked for explicitly, an existing dataset is refused, stale or not, naming what differs
    with pytest.raises(DatasetError, match=r"already exists and is stale: action_noise 0.05 cached, 0.1 wanted"):
        build_dataset("Hopper-v5", "medium", 100, action_noise=0.1, behaviours_dir=behaviours)
    with pytest.raises(DatasetError, match=r"medium-v0: dataset 'fedora/hopper/medium-v0' already exists \("):
        build_dataset("Hopper-v5", "medium", 100, behaviours_dir=behaviours)


def test_an_unkeyed_cache_from_before_is_rebuilt(tmp_path, minari_root, capsys):
    old = [
        {
            "observations": np.zeros((3, OBS_DIM)),
            "actions": np.zeros((2, ACT_DIM), dtype=np.float32),
            "rewards": np.zeros(2),
            "terminations": np.array([False, True]),
            "truncations": np.zeros(2, dtype=bool),
        }
    ]
    write_minari_dataset("fedora/hopper/random-v0", old * 200, "Hopper-v5", "old", minari_root)
    out = build_partition("Hopper-v5", "random=1", 100, tmp_path / "p", progress=False)
    assert "stale: it records no provenance" in capsys.readouterr().err
    assert load_partition_client(out, 0)[0].rewards.any()  # collected anew, not the old all-zero episodes


def test_a_partition_is_drawn_the_same_whatever_size_the_cache_grew_to(tmp_path):
    small = build_partition("Hopper-v5", "random=2", 100, tmp_path / "small", progress=False)
    build_partition("Hopper-v5", "random=2", 3000, tmp_path / "large", progress=False)  # the cache grows
    again = build_partition("Hopper-v5", "random=2", 100, tmp_path / "again", progress=False)
    for client in range(2):
        np.testing.assert_array_equal(
            load_partition_client(small, client)[0].observations, load_partition_client(again, client)[0].observations
        )


def test_a_stale_built_in_partition_is_rebuilt(tmp_path):
    sets = ["task=pendulum", "client_mix={expert: 1}", "transitions_per_client=100", f"data_dir={tmp_path / 'd'}"]
    config = load_config(None, sets)
    messages = []
    partition = ensure_partition(config, progress=messages.append)
    manifest_path = partition / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    provenance = get_task("pendulum").partition_provenance({"expert": 1}, 100, 0)
    assert manifest["provenance"] == json.loads(json.dumps(provenance))
    messages.clear()
    assert ensure_partition(config, progress=messages.append) == partition and messages == []  # current: reused
    manifest["provenance"]["code"] = "0" * 64  # as if built by other behaviour code
    manifest_path.write_text(json.dumps(manifest))
    ensure_partition(config, progress=messages.append)
    assert messages[0].endswith(
        f"stale: code '{'0' * 19}...' cached, '{get_task('pendulum').data_provenance()['code'][:19]}...' wanted"
    )
    assert read_partition_manifest(partition)["provenance"]["code"] != "0" * 64


def test_reference_returns_are_measured_again_when_their_key_changes(tmp_path):
    task = get_task("pendulum")
    first = task.reference_returns(tmp_path)
    cached_path = tmp_path / "pendulum" / "reference_returns.json"
    cached = json.loads(cached_path.read_text())
    assert cached["provenance"]["episodes"] == task.reference_episodes
    cached_path.write_text(json.dumps({**cached, "expert": 12345.0}))
    assert task.reference_returns(tmp_path)[1] == 12345.0  # same key: the cache stands
    cached_path.write_text(json.dumps({**cached, "expert": 12345.0, "provenance": {**cached["provenance"], "seed": 1}}))
    assert task.reference_returns(tmp_path) == pytest.approx(first)  # stale: measured again


def write_d4rl(path: Path, episodes: int, length: int, offset: float) -> Path:
    """A D4RL-format file of ``episodes`` truncated episodes; observation column 0 numbers the rows."""
    n = episodes * length
    rng = np.random.default_rng(int(offset))
    observations = rng.standard_normal((n, OBS_DIM)).astype(np.float32)
    observations[:, 0] = offset + np.arange(n)
    timeouts = (np.arange(n) % length) == length - 1
    with h5py.File(path, "w") as file:
        for key, value in {
            "observations": observations,
            "actions": rng.uniform(-1, 1, (n, ACT_DIM)).astype(np.float32),
            "rewards": rng.standard_normal(n).astype(np.float32),
            "terminals": np.zeros(n, dtype=bool),
            "timeouts": timeouts,
        }.items():
            file.create_dataset(key, data=value)
    return path


def test_cli_build_from_d4rl_files(tmp_path, capsys):
    expert = write_d4rl(tmp_path / "expert-data.hdf5", episodes=20, length=11, offset=0.0)
    medium = write_d4rl(tmp_path / "hopper-medium-v2.hdf5", episodes=20, length=11, offset=1e6)
    out = tmp_path / "part"
    base = [
        "data",
        "build",
        "Hopper-v5",
        "--spec",
        "expert=2,medium=1",
        "--size",
        "30",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert fedora_main([*base, "--from", f"expert={expert}", "--from", str(medium)]) == 0
    manifest = read_partition_manifest(out)
    assert [c["level"] for c in manifest["clients"]] == ["expert", "expert", "medium"]
    levels = manifest["provenance"]["levels"]
    assert levels["medium"]["source"] == str(medium) and len(levels["expert"]["sha256"]) == 64
    expert_rows = set(load_source(str(expert)).observations[:, 0])
    for client, level in enumerate(["expert", "expert", "medium"]):
        rows = load_partition_client(out, client)[0].observations[:, 0]
        assert (set(rows) <= expert_rows) == (level == "expert") and len(rows) >= 30
    capsys.readouterr()

    bad = [
        (["--from", str(tmp_path / "data.hdf5")], "cannot tell its level from the name"),
        (["--from", f"random={expert}"], "level(s) random have a source but no clients"),
        (["--from", f"expert={expert}", "--from", f"expert={medium}"], "level 'expert' already has source"),
    ]
    for extra, message in bad:
        assert fedora_main([*base, *extra]) == 2
        assert message in capsys.readouterr().err
    wide = tmp_path / "wide-expert.hdf5"
    with h5py.File(wide, "w") as file:
        for key, value in {
            "observations": np.zeros((4, 17), np.float32),
            "actions": np.zeros((4, 6), np.float32),
            "rewards": np.zeros(4, np.float32),
            "terminals": np.array([0, 1, 0, 1], bool),
            "timeouts": np.zeros(4, bool),
        }.items():
            file.create_dataset(key, data=value)
    assert fedora_main([*base, "--from", str(wide), "--from", str(medium)]) == 2
    assert "wide-expert.hdf5: obs dim 17, action dim 6, but Hopper-v5 has 11 and 3" in capsys.readouterr().err


def test_behaviours_command_prints_committed_levels_against_both_references(capsys, tmp_path, monkeypatch):
    assert fedora_main(["behaviours", "hopper"]) == 0
    lines = capsys.readouterr().out.splitlines()
    expert = next(line for line in lines if " expert:" in line)
    manifest = json.loads(
        (Path(__file__).resolve().parent.parent / "common/tasks/mujoco/behaviours/Hopper-v5/expert.json").read_text()
    )
    assert f"return {manifest['return_mean']:8.1f}" in expert and expert.endswith("100.0 v5")
    d4rl = (manifest["return_mean"] + 20.272305) / (3234.3 + 20.272305) * 100
    assert f"{d4rl:6.1f} D4RL" in expert
    # A task with only its random level committed (as Walker2d had before its expert): said, not an error.
    (tmp_path / "Walker2d-v5").mkdir()
    (tmp_path / "Walker2d-v5/random.json").write_text((policies.BEHAVIOURS_DIR / "Walker2d-v5/random.json").read_text())
    monkeypatch.setattr(policies, "BEHAVIOURS_DIR", tmp_path)
    assert fedora_main(["behaviours", "walker2d"]) == 0
    out = capsys.readouterr().out
    assert "no v5 expert yet" in out and "walker2d: not committed yet: medium, medium-replay, expert" in out


def test_cli_build_from_a_minari_dataset_by_id_and_by_directory(tmp_path, minari_root):
    rng = np.random.default_rng(0)
    episodes = [
        {
            "observations": rng.standard_normal((21, OBS_DIM)),
            "actions": rng.uniform(-1, 1, (20, ACT_DIM)),
            "rewards": rng.standard_normal(20),
            "terminations": np.arange(20) == 19,
            "truncations": np.zeros(20, dtype=bool),
        }
        for _ in range(10)
    ]
    directory = write_minari_dataset("mujoco/hopper/expert-v0", episodes, "Hopper-v5", "test", minari_root)
    for index, source in enumerate(["mujoco/hopper/expert-v0", f"expert={directory}"]):
        out = tmp_path / f"part{index}"
        assert (
            fedora_main(
                [
                    "data",
                    "build",
                    "Hopper-v5",
                    "--spec",
                    "expert=2",
                    "--size",
                    "40",
                    "--out",
                    str(out),
                    "--from",
                    source,
                    "--no-progress",
                ]
            )
            == 0
        )
        manifest = read_partition_manifest(out)
        assert [c["transitions"] for c in manifest["clients"]] == [40, 40]
        assert len(manifest["provenance"]["levels"]["expert"]["sha256"]) == 64
    assert (
        read_partition_manifest(tmp_path / "part0")["provenance"]["levels"]["expert"]["sha256"]
        == read_partition_manifest(tmp_path / "part1")["provenance"]["levels"]["expert"]["sha256"]
    )


def test_a_level_cached_by_a_twin_process_mid_build_leaves_the_partition_as_built_alone(
    tmp_path, minari_root, monkeypatch
):
    behaviours = tmp_path / "behaviours"
    write_actor(behaviours, "medium", seed=0)
    options = {"behaviours_dir": behaviours, "progress": False}
    alone = build_partition("Hopper-v5", "medium=2", 100, tmp_path / "alone", **options)
    shutil.rmtree(minari_root / "fedora/hopper/medium-v0")
    original = levels.collect_episodes

    def collect_beside_a_twin(*args, **kwargs):
        episodes = original(*args, **kwargs)
        monkeypatch.setattr(levels, "collect_episodes", original)  # the twin collects as usual
        build_dataset("Hopper-v5", "medium", 100, **options)  # and finishes first
        return episodes

    monkeypatch.setattr(levels, "collect_episodes", collect_beside_a_twin)
    raced = build_partition("Hopper-v5", "medium=2", 100, tmp_path / "raced", **options)
    assert read_partition_manifest(raced) == read_partition_manifest(alone)
    for client in (0, 1):
        for field, values in vars(load_partition_client(raced, client)[0]).items():
            if isinstance(values, np.ndarray):
                np.testing.assert_array_equal(values, getattr(load_partition_client(alone, client)[0], field))


def test_each_seed_has_its_own_level_cache(tmp_path, minari_root, capsys, monkeypatch):
    """A grid's seeds side by side: building seed 1 neither replaces seed 0's cache nor makes it rebuild."""
    behaviours = tmp_path / "behaviours"
    write_actor(behaviours, "medium", seed=0)
    options = {"behaviours_dir": behaviours, "progress": False}
    build_partition("Hopper-v5", "medium=1", 100, tmp_path / "s0", seed=0, **options)
    build_partition("Hopper-v5", "medium=1", 100, tmp_path / "s1", seed=1, **options)
    assert read_provenance(minari_root / "fedora/hopper/medium-v0")["seed"] == 0
    assert read_provenance(minari_root / "fedora/hopper/seed-1/medium-v0")["seed"] == 1
    cached = {seed: load_source(f"fedora/hopper/{prefix}medium-v0") for seed, prefix in ((0, ""), (1, "seed-1/"))}
    assert not np.array_equal(cached[0].observations[:10], cached[1].observations[:10])

    def no_collection(*args, **kwargs):
        raise AssertionError("seed 0's cached level was collected again")

    monkeypatch.setattr(levels, "collect_episodes", no_collection)
    again = build_partition("Hopper-v5", "medium=1", 100, tmp_path / "s0-again", seed=0, **options)
    assert read_partition_manifest(again) == read_partition_manifest(tmp_path / "s0")
    assert capsys.readouterr().err == ""
