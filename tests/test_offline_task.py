"""task: offline: a federation over the user's own datasets (three formats, asymmetric bounds, no simulator)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.learner import LocalLearner, ModelSpec, initial_vectors
from common.data.formats import load_source
from common.runs.benchmark import synthetic_dataset
from common.runs.config import ConfigError, ExperimentConfig, load_config, objective, resolve
from fedora_server.cli import main
from tests import offline_data as data

REPO = Path(__file__).resolve().parents[1]
LOW, HIGH = tuple(data.LOW.tolist()), tuple(data.HIGH.tolist())


def numpy_act(path: Path, observations: np.ndarray) -> np.ndarray:
    """The exported policy with numpy alone."""
    weights = np.load(path)
    layers = sum(1 for key in weights.files if key.startswith("W"))
    low, high = weights["action_low"], weights["action_high"]
    x = observations.astype(np.float32)
    for i in range(layers):
        x = x @ weights[f"W{i}"] + weights[f"b{i}"]
        x = np.maximum(x, 0) if i < layers - 1 else (high + low) / 2 + (high - low) / 2 * np.tanh(x)
    return x


def test_symmetric_bounds_keep_the_scalar_spec_and_its_fingerprints():
    spec = ModelSpec.bounded(3, (-2.0, -2.0), (2.0, 2.0), (8, 8))
    assert spec == ModelSpec(3, 2, 2.0, (8, 8))
    asymmetric = ModelSpec.bounded(3, LOW, HIGH, (8, 8))
    assert asymmetric.actor_fingerprint() != ModelSpec(3, 2, 3.0, (8, 8)).actor_fingerprint()
    assert asymmetric.actor().state_dict().keys() == spec.actor().state_dict().keys()  # bounds never packed


def test_asymmetric_bounds_single_and_batched_learners_agree_and_act_within_them():
    torch.set_num_threads(1)
    spec = ModelSpec.bounded(5, LOW, HIGH, (16, 16))
    config = resolve(ExperimentConfig(algorithm="fedora", batch_size=32))
    datasets = [synthetic_dataset(n, 5, 2, seed=i) for i, n in enumerate((120, 90))]
    datasets = [
        type(d)(
            d.observations,
            np.clip(d.actions, data.LOW, data.HIGH),
            d.rewards,
            d.next_observations,
            d.terminals,
            d.timeouts,
        )
        for d in datasets
    ]
    singles = [
        LocalLearner(spec, objective(config), d, 3e-4, 3e-4, torch.device("cpu"), s) for d, s in zip(datasets, (1, 2))
    ]
    batched = BatchedLearner(spec, objective(config), datasets, 3e-4, 3e-4, torch.device("cpu"), (1, 2))
    actor, critic = initial_vectors(spec, 0)
    expected = [learner.run_round(actor, critic, 6) for learner in singles]
    got = batched.run_round(actor, critic, [6, 6])
    for one, many in zip(expected, got):
        np.testing.assert_allclose(one.actor_vector, many.actor_vector, rtol=1e-5, atol=1e-6)
    actions = singles[0].actor(torch.randn(2000, 5) * 50).detach().numpy()
    assert (actions >= data.LOW).all() and (actions <= data.HIGH).all()
    assert actions[:, 1].min() < 0.5 and actions[:, 1].max() > 2.5  # the second dimension spans [0, 3], not [-3, 3]


def three_clients(directory: Path) -> dict[str, str]:
    """alice: .npz, bob: D4RL HDF5, carol: a Minari dataset directory; in a folder of their own, apart from the
    run's output directory, whose path the server's files do name."""
    directory = directory / "owners"
    directory.mkdir(exist_ok=True)
    return {
        "alice": str(data.write_npz(directory / "alice.npz", data.episodes(1, 3, 100))),
        "bob": str(data.write_d4rl(directory / "bob.hdf5", data.episodes(2, 3, 100))),
        "carol": str(data.write_minari(directory / "minari", "own/carol-v0", data.episodes(3, 3, 100))),
    }


def only_run(runs: Path) -> Path:
    [run_dir] = list(runs.iterdir())
    return run_dir


@pytest.mark.slow
@pytest.mark.parametrize("processes", [False, True], ids=["simulation", "processes"])
def test_offline_federation_of_three_formats_with_asymmetric_bounds_and_no_simulator(tmp_path, processes):
    clients = three_clients(tmp_path)
    bounds = {"action_low": list(LOW), "action_high": list(HIGH)}
    config = data.write_config(tmp_path / "own.yaml", clients, **bounds, state_normalization="federated")
    result = data.fedora(tmp_path, "run", str(config), *(["--processes"] if processes else []))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    run_dir = only_run(tmp_path / "runs")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "finished" and summary["evaluated_online"] is False
    assert "not evaluated online" in result.stdout
    rows = (run_dir / "metrics.csv").read_text()
    for name in clients:  # what the server has each round: J_i, J_fed, weights, losses
        for column in ("policy_value", "federated_policy_value", "actor_weight", "critic_loss"):
            assert f"{column}/{name}" in rows
    # the SuperLink side is given no data: no client path in its config, summary, metrics or log
    for server_file in ("config.yaml", "summary.json", "metrics.csv", "logs/superlink.log"):
        text = (run_dir / server_file).read_text() if (run_dir / server_file).is_file() else ""
        assert not any(str(Path(path).parent) in text for path in clients.values()), server_file
    actions = numpy_act(run_dir / "policy.npz", np.random.default_rng(0).normal(size=(5000, 3)) * 20)
    assert (actions >= data.LOW).all() and (actions <= data.HIGH).all()
    # the clients' moments pooled before round 1, each file in its format; every fit used them
    count = sum(len(load_source(path).observations) for path in clients.values())
    pooled = f"state normalization from 3 clients' moments ({count} observations)"
    assert pooled in (run_dir / "logs/flower.log").read_text()
    data.check_recorded(run_dir, clients)


@pytest.mark.slow
def test_offline_federation_evaluated_in_a_gymnasium_environment(tmp_path):
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(0)
    columns = {k: [] for k in ("observations", "actions", "rewards", "next_observations", "terminals", "timeouts")}
    observation, _ = env.reset(seed=0)
    for step in range(300):
        action = rng.uniform(-2, 2, size=1).astype(np.float32)
        next_observation, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(
            columns, (observation, action, reward, next_observation, terminated, truncated or step == 299)
        ):
            columns[key].append(value)
        observation = env.reset()[0] if terminated or truncated else next_observation
    np.savez(tmp_path / "pendulum.npz", **{k: np.asarray(v, dtype=np.float32) for k, v in columns.items()})
    clients = {"a": str(tmp_path / "pendulum.npz")}
    config = data.write_config(
        tmp_path / "own.yaml",
        clients,
        observation_dim=3,
        action_low=[-2.0],
        action_high=[2.0],
        eval_env="Pendulum-v1",
        reference_returns=[-1200.0, -150.0],
        eval_episodes=0,
        final_eval_episodes=1,
        engine="batched",  # the server's evaluation; Flower's path is the test's above
    )
    result = data.fedora(tmp_path, "run", str(config))
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((only_run(tmp_path / "runs") / "summary.json").read_text())
    assert np.isfinite(summary["final_return"]) and np.isfinite(summary["final_normalized_score"])
    weights = np.load(only_run(tmp_path / "runs") / "policy.npz")
    assert float(weights["max_action"]) == 2.0 and "action_low" not in weights.files  # the symmetric case


def bad_case(tmp_path: Path, case: str) -> tuple[dict[str, str], str]:
    """Three good clients with one file spoiled; returns the clients and what the error line must name."""
    clients = three_clients(tmp_path)
    eps = data.episodes(2, 3, 100)
    bob = Path(clients["bob"])
    flat = data.flat(eps)
    if case == "nan":
        spoiled = flat["rewards"].copy()
        spoiled[7] = np.nan
        data.write_d4rl(bob, eps, rewards=spoiled)
        return clients, "'rewards'"
    if case == "missing-field":
        with __import__("h5py").File(bob, "w") as file:
            for key in ("observations", "actions", "rewards", "terminals"):
                file.create_dataset(key, data=flat[key])
        return clients, "'timeouts'"
    if case == "spaces":
        data.write_d4rl(bob, data.episodes(2, 3, 100, obs_dim=4))
        return clients, "'observations' has width 4"
    spoiled = flat["actions"].copy()
    spoiled[5, 1] = -0.5  # below action_low[1] = 0
    data.write_d4rl(bob, eps, actions=spoiled)
    return clients, "-0.5 is outside the bounds [0, 3]"


@pytest.mark.parametrize("case", ["nan", "missing-field", "spaces", "actions-outside-bounds"])
def test_a_bad_client_file_fails_before_training_with_one_line(tmp_path, capsys, monkeypatch, case):
    clients, named = bad_case(tmp_path, case)
    config = data.write_config(tmp_path / "own.yaml", clients, action_low=list(LOW), action_high=list(HIGH))
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(config)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and named in error, error
    assert "bob.hdf5" in error
    assert not (tmp_path / "runs").exists()  # nothing written


def test_a_reply_whose_size_differs_from_the_declared_one_is_dropped(tmp_path, monkeypatch):
    """An operator's enrolment (declared_dataset_sizes) is the only |D_i| a task-offline server checks."""
    clients = three_clients(tmp_path)  # 300 transitions each
    config = data.write_config(
        tmp_path / "own.yaml",
        clients,
        action_low=list(LOW),
        action_high=list(HIGH),
        engine="batched",
        declared_dataset_sizes={"alice": 300, "carol": 301},  # bob undeclared: not checked
    )
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    assert main(["run", str(config)]) == 0
    with (only_run(tmp_path / "runs") / "metrics.csv").open() as file:
        rows = list(csv.DictReader(file))
    assert [(row["clients_used"], row["dropped_clients"]) for row in rows] == [("2", "carol")] * 2


@pytest.mark.parametrize("sizes", ["{alice: 0}", "{../x: 300}"])
def test_declared_sizes_are_positive_and_named_like_clients(sizes):
    with pytest.raises(ConfigError, match="declared_dataset_sizes"):
        load_config(None, ["task=offline", f"declared_dataset_sizes={sizes}"])
