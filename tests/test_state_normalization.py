"""state_normalization: federated: the server pools each client's observation count, sum and sum of squares into
the mean and std of the pooled data; clients train, the server evaluates and the exported policy acts, on
(s - mean) / std."""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from flwr.common import Code, GetPropertiesRes, Status, ndarrays_to_parameters
from flwr.server import SimpleClientManager
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common.data.normalization import STD_EPSILON, MomentsError, ObservationMoments, StateNormalization, pooled
from common.data.transitions import load_npz
from common.runs.benchmark import synthetic_dataset
from common.runs.config import load_config
from common.runs.evaluation import evaluate_actor
from common.runs.server import FederatedServer
from common.tasks import get_task
from common.tasks.base import rollout
from fedora_client.fit import normalized
from fedora_server.cli import main
from tests import offline_data as data
from tests.cli_runs import TINY
from tests.offline_data import check_recorded
from tests.strategy_rounds import NamedProxy, logged_messages, make_strategy

LOW, HIGH = tuple(data.LOW.tolist()), tuple(data.HIGH.tolist())


def client_files(directory: Path) -> dict[str, str]:
    """Two clients whose observations have different scales and offsets, so the pooled numbers differ from
    either client's and from (0, 1)."""
    directory.mkdir(parents=True, exist_ok=True)
    files = {}
    for seed, (name, offset, scale) in enumerate((("alice", 5.0, 1.0), ("bob", -3.0, 20.0))):
        arrays = data.flat(data.episodes(seed, 2, 100))
        for key in ("observations", "next_observations"):
            arrays[key] = (arrays[key] * scale + offset).astype(np.float32)
        files[name] = str(directory / f"{name}.npz")
        np.savez(files[name], **arrays)
    return files


def write_config(path: Path, clients: dict[str, str], **extra) -> Path:
    bounds = {"action_low": list(LOW), "action_high": list(HIGH), "state_normalization": "federated"}
    return data.write_config(path, clients, **{**bounds, **extra})


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        hnp.arrays(
            np.float32,
            st.tuples(st.integers(1, 40), st.just(3)),
            elements=st.floats(-1e3, 1e3, width=32),
        ),
        min_size=1,
        max_size=4,
    ),
    st.floats(-1e3, 1e3),
)
def test_pooled_moments_give_the_pooled_datas_mean_and_std(parts, offset):
    parts = [(part + np.float32(offset)).astype(np.float32) for part in parts]
    moments = [
        ObservationMoments.from_npy(
            ObservationMoments(len(p), p.astype(np.float64).sum(0), np.square(p.astype(np.float64)).sum(0)).to_npy(),
            3,
        )
        for p in parts
    ]
    got = pooled(moments)
    everything = np.concatenate(parts).astype(np.float64)
    scale = 1.0 + np.abs(everything).max()
    np.testing.assert_allclose(got.mean, everything.mean(axis=0), rtol=1e-12, atol=1e-12 * scale)
    # E[x^2] - mean^2 loses digits to cancellation when |mean| >> std: float64 rounding of scale^2
    np.testing.assert_allclose(got.std, everything.std(axis=0) + STD_EPSILON, rtol=1e-6, atol=1e-6 * scale)
    assert np.all(got.std >= STD_EPSILON)


def good_moments(obs_dim: int = 3) -> ObservationMoments:
    return ObservationMoments(4, np.arange(obs_dim, dtype=np.float64), np.full(obs_dim, 10.0))


def npy(vector: np.ndarray) -> bytes:
    stream = io.BytesIO()
    np.save(stream, vector)
    return stream.getvalue()


BAD_MOMENTS = {
    "wrong-width": good_moments(4).to_npy(),
    "nan": npy(np.array([4.0, np.nan, 1, 2, 1, 1, 1])),
    "negative-count": npy(np.array([-4.0, 0, 1, 2, 1, 1, 1])),
    "fractional-count": npy(np.array([2.5, 0, 1, 2, 1, 1, 1])),
    "negative-square": npy(np.array([4.0, 0, 1, 2, 1, -1, 1])),
    "float32": npy(np.zeros(7, dtype=np.float32)),
    "pickled": npy(np.array([None] * 7, dtype=object)),
    "garbage": b"\x93NUMPY garbage",
    "huge": b"\x93NUMPY" + bytes(10**6),
    "not-bytes": "1,2,3",
    "missing": None,
}


@pytest.mark.parametrize("case", sorted(BAD_MOMENTS))
def test_malformed_moments_are_refused_with_a_reason(case):
    with pytest.raises(MomentsError):
        ObservationMoments.from_npy(BAD_MOMENTS[case], 3)


def test_the_server_leaves_malformed_moments_out_with_one_warning_each(tmp_path, caplog):
    clients = client_files(tmp_path / "owners")
    config = load_config(write_config(tmp_path / "own.yaml", clients, observation_dim=3))
    server = FederatedServer.start(config, tmp_path / "run")
    assert server.wants_observation_moments
    alice = ObservationMoments.of(load_npz(clients["alice"]))
    replies = {"alice": alice.to_npy(), **{f"bad-{case}": blob for case, blob in BAD_MOMENTS.items()}}
    with caplog.at_level(logging.WARNING, logger="fedora.server"):
        normalization = server.pool_observation_moments(replies)
    expected = pooled([alice])
    np.testing.assert_array_equal(normalization.mean, expected.mean)
    np.testing.assert_array_equal(normalization.std, expected.std)
    warned = [record.getMessage() for record in caplog.records if record.levelno == logging.WARNING]
    assert len(warned) == len(BAD_MOMENTS) and all(any(f"bad-{c} " in w for w in warned) for c in BAD_MOMENTS)


def test_a_client_refuses_a_fit_config_without_the_servers_mean_and_std(tmp_path):
    dataset = load_npz(client_files(tmp_path)["alice"])
    with pytest.raises(ValueError, match="client-a: the server's fit config"):
        normalized(dataset, {}, "client-a")
    mean, std = StateNormalization(np.ones(3), np.full(3, 2.0)).to_wire()
    with pytest.raises(ValueError, match="not positive"):
        normalized(dataset, {"observation-mean": mean, "observation-std": "1,0,1"}, "client-a")
    done = normalized(dataset, {"observation-mean": mean, "observation-std": std}, "client-a")
    np.testing.assert_allclose(done.next_observations, (dataset.next_observations - 1) / 2, rtol=1e-6)


def test_batched_engine_trains_on_the_pooled_datas_mean_and_std(tmp_path, monkeypatch):
    clients = client_files(tmp_path / "owners")
    config = write_config(tmp_path / "own.yaml", clients, engine="batched")
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(config)]) == 0
    [run_dir] = list((tmp_path / "runs").iterdir())
    check_recorded(run_dir, clients)


@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        ({"task": "offline", "algorithm": "fedora"}, "federated"),
        ({"task": "offline", "algorithm": "fed-ac"}, "federated"),
        ({"task": "offline", "algorithm": "centralized"}, "federated"),
        ({"task": "offline", "algorithm": "individual"}, "none"),  # each client alone: nothing pooled
        ({"task": "offline", "algorithm": "fedora", "state_normalization": "none"}, "none"),
        ({"task": "hopper", "algorithm": "fedora"}, "none"),  # the paper's tasks: as the authors' code
        ({"task": "turtlebot", "algorithm": "centralized"}, "none"),
        ({"task": "hopper", "algorithm": "fedora", "state_normalization": "federated"}, "federated"),
        ({"task": "offline", "algorithm": "fed-a", "dp": "fixed", "weighting": "uniform"}, "none"),  # un-noised sums
    ],
)
def test_unset_state_normalization_is_federated_on_the_users_own_data_only(settings, expected):
    assert load_config(settings=settings).state_normalization == expected


@pytest.mark.parametrize("algorithm", ["centralized", "individual"])
def test_a_baseline_on_the_users_own_files_trains_as_its_default_normalization_says(tmp_path, monkeypatch, algorithm):
    """task offline without eval_env: the baselines read each client's own file, run unevaluated, and export;
    centralized TD3-BC on the pooled data's mean and std (the default there), individual on raw states."""
    clients = client_files(tmp_path / "owners")
    bounds = {"action_low": list(LOW), "action_high": list(HIGH)}
    config = data.write_config(tmp_path / "own.yaml", clients, algorithm=algorithm, **bounds)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(config)]) == 0
    [run_dir] = list((tmp_path / "runs").iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["evaluated_online"] is False and summary["rounds"] == 2
    exported = np.load(run_dir / "policy.npz")
    if algorithm == "centralized":
        mean, std = data.pooled_from_files(clients)
        np.testing.assert_allclose(exported["observation_mean"], mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(exported["observation_std"], std, rtol=1e-9, atol=1e-9)
    else:
        assert "observation_mean" not in exported.files


def test_d3rlpys_baselines_on_the_users_own_files_are_one_line(tmp_path, capsys, monkeypatch):
    bounds = {"action_low": list(LOW), "action_high": list(HIGH)}
    config = data.write_config(tmp_path / "own.yaml", client_files(tmp_path / "owners"), algorithm="cql", **bounds)
    monkeypatch.chdir(tmp_path)
    assert main(["run", str(config)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "'algorithm'" in error and "task offline" in error, error
    assert not (tmp_path / "runs").exists()


def test_centralized_td3_bc_normalizes_with_the_pooled_datas_mean_and_std(tmp_path, monkeypatch):
    """TD3-BC's own normalization for the pooled baseline: the moments of every client's partition file,
    pooled as a federation's server pools them, are numpy's mean and std of the pooled data (+ 1e-3)."""
    monkeypatch.chdir(tmp_path)
    sets = [*TINY, "algorithm=centralized", "state_normalization=federated", "rounds=1", "data_dir=data"]
    assert main(["run", *(arg for item in sets for arg in ("--set", item))]) == 0
    [run_dir] = list((tmp_path / "runs").iterdir())
    files = sorted((tmp_path / "data").rglob("client_*.npz"))
    assert len(files) == 2
    observations = np.concatenate([load_npz(path).observations for path in files]).astype(np.float64)
    exported = np.load(run_dir / "policy.npz")
    np.testing.assert_allclose(exported["observation_mean"], observations.mean(axis=0), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(exported["observation_std"], observations.std(axis=0) + STD_EPSILON, rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("setting", "named"),
    [
        (["state_normalization=zscore"], "one of none, federated"),
        (["state_normalization=federated", "algorithm=individual"], "none for algorithm individual"),
        (["state_normalization=federated", "dp=fixed", "weighting=uniform"], "none with dp"),
    ],
)
def test_a_bad_setting_is_one_line_naming_the_field(tmp_path, capsys, monkeypatch, setting, named):
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "own.yaml", client_files(tmp_path / "owners"), state_normalization="none")
    assert main(["run", str(config), *(arg for item in setting for arg in ("--set", item))]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "'state_normalization'" in error and named in error, error
    assert not (tmp_path / "runs").exists()


def test_the_servers_online_evaluation_acts_on_normalized_raw_observations():
    task = get_task("pendulum")
    actor = task.model_spec((16, 16)).actor()
    normalization = StateNormalization(np.array([0.5, -0.5, 1.0]), np.array([0.1, 2.0, 4.0]))

    @torch.no_grad()
    def by_hand(observations: np.ndarray, _: list[int]) -> np.ndarray:
        return actor(torch.as_tensor(((observations - normalization.mean) / normalization.std).astype(np.float32)))

    expected = rollout(task, lambda o, i: by_hand(o, i).numpy(), 2, seed=3)
    assert evaluate_actor(task, actor, 2, 3, normalization) == expected
    assert evaluate_actor(task, actor, 2, 3) != expected


class MomentsProxy(NamedProxy):
    """A node answering get_properties with its name and the moments it was given (or raising them)."""

    def __init__(self, cid: str, name: str, moments: object) -> None:
        super().__init__(cid)
        self.name, self.moments, self.asked = name, moments, []

    def get_properties(self, ins, *args, **kwargs) -> GetPropertiesRes:
        self.asked.append(dict(ins.config))
        if isinstance(self.moments, Exception):
            raise self.moments
        return GetPropertiesRes(Status(Code.OK, ""), {"client-name": self.name, "observation-moments": self.moments})


def test_the_strategy_asks_every_node_once_before_round_1_and_sends_the_pooled_numbers(tmp_path):
    strategy = make_strategy(tmp_path, state_normalization="federated")
    rng = np.random.default_rng(0)
    good = [ObservationMoments.of(synthetic_dataset(50 + 10 * k, 3, 1, seed=k)) for k in range(2)]
    proxies = [
        MomentsProxy("n0", "client-000", good[0].to_npy()),
        MomentsProxy("n1", "client-001", good[1].to_npy()),
        MomentsProxy("n2", "client-002", npy(rng.normal(size=9))),  # the width of 4 dimensions
        MomentsProxy("n3", "client-003", RuntimeError("dataset gone")),
    ]
    manager = SimpleClientManager()
    for proxy in proxies:
        manager.register(proxy)
    parameters = ndarrays_to_parameters([strategy.server.actor_vector, strategy.server.critic_vector])
    with logged_messages() as messages:
        instructions = strategy.configure_fit(1, parameters, manager)
        strategy.configure_fit(2, parameters, manager)
    expected = pooled(good)
    assert len(instructions) == 4
    for _, fit_ins in instructions:
        got = StateNormalization.from_wire(fit_ins.config["observation-mean"], fit_ins.config["observation-std"], 3)
        np.testing.assert_array_equal(got.mean, expected.mean)
        np.testing.assert_array_equal(got.std, expected.std)
    assert all(len(proxy.asked) == 1 and proxy.asked[0] == {"observation-moments": True} for proxy in proxies)
    left_out = [m for m in messages if "client-002" in m or "n3" in m]
    assert len(left_out) == 2 and all("\n" not in m for m in left_out), messages
