"""Trustworthy runs: weights a liar cannot capture, failures that fail, no state crossing runs, safe resume."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from flwr.app import Context, Message, RecordDict
from flwr.common import FitIns, ndarrays_to_parameters, parameters_to_ndarrays
from flwr.compat.common.recorddict_compat import (
    fitins_to_recorddict,
    recorddict_to_fitres,
)
from flwr.supercore.task_identity import TaskIdentity
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.aggregation import (
    cap_weights,
    client_weights,
    clip_sizes,
    weighted_average,
)
from common.algorithm.learner import ModelSpec, initial_vectors
from common.data.partitions import client_dataset_path
from common.runs.client_state import ClientStateFiles
from common.runs.config import ConfigError, load_config, to_json
from common.runs.datasets import ensure_partition
from common.runs.recorder import RunRecorder, read_metrics, save_checkpoint, write_resolved_config
from common.runs.rundir import new_run_dir
from common.runs.server import FederatedServer, RunFailed
from common.tasks import get_task
from fedora_client.app import app as client_app
from fedora_server.app import server_fn
from fedora_server.cli import main as fedora_main
from tests.strategy_rounds import SPEC, make_strategy, reply

# --- weights: sum to one, the cap holds, a liar's claim buys a bounded share whatever the scale of J -----

clients = st.integers(min_value=2, max_value=50)
honest_values = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)
huge = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False)


def test_the_cap_holds_when_the_other_weights_are_subnormal():
    """Found by the property test below in CI: one weight 1 - tiny, the rest subnormal. Scaling the subnormal
    weights by the free mass underflowed to 0, and renormalizing gave the capped client everything."""
    weights = np.array([5e-324] * 24 + [1.0])
    capped = cap_weights(weights, 0.5)
    assert capped.max() <= 0.5 + 1e-12 and capped.sum() == pytest.approx(1.0)
    assert capped[-1] == pytest.approx(0.5)


@settings(max_examples=300, deadline=None)
@given(
    data=st.data(), count=clients, liar_value=huge, liar_size=st.floats(min_value=1, max_value=1e12, allow_nan=False)
)
def test_weights_sum_to_one_and_no_liar_passes_the_cap(data, count, liar_value, liar_size):
    values = data.draw(st.lists(honest_values, min_size=count - 1, max_size=count - 1)) + [liar_value]
    sizes = data.draw(st.lists(st.integers(1, 100_000), min_size=count - 1, max_size=count - 1)) + [liar_size]
    cap = data.draw(st.floats(min_value=1.0 / count, max_value=1.0))
    temperature = data.draw(st.sampled_from([0.01, 0.1, 1.0]))
    guarded = data.draw(st.booleans())
    sizes_used = clip_sizes(sizes, 10.0) if guarded else np.asarray(sizes, dtype=np.float64)
    weights = cap_weights(client_weights(values, sizes_used, temperature, guard_band=3.0 if guarded else None), cap)
    assert np.all(np.isfinite(weights)) and np.all(weights >= 0)
    assert weights.sum() == pytest.approx(1.0, abs=1e-9)
    assert weights.max() <= cap + 1e-9
    vectors = [np.full(4, float(i), dtype=np.float32) for i in range(count)]
    assert np.all(np.isfinite(weighted_average(vectors, weights)))


@settings(max_examples=200, deadline=None)
@given(data=st.data(), count=clients, liar_value=huge, scale=st.sampled_from([1.0, 100.0, 1e4]))
def test_the_guard_bounds_a_liar_in_weight_space_whatever_the_scale_of_j(data, count, liar_value, scale):
    honest = [scale * v for v in data.draw(st.lists(st.floats(-1, 1), min_size=count - 1, max_size=count - 1))]
    weights = client_weights(honest + [liar_value], [5000] * count, 0.1, guard_band=3.0)
    # beta J_i is clipped to median ± 3: the liar weighs at most e^6 times any client of its size
    assert weights[-1] <= np.exp(6.0) * weights[:-1].min() * (1 + 1e-9)


def test_the_cap_holds_when_the_other_weights_underflow():
    weights = client_weights([1e6, 0.0, 0.0, 0.0, 0.0, 0.0], [100] * 6, 0.1)  # exp(-1e5): the others are 0
    capped = cap_weights(weights, 0.2)
    assert capped.sum() == pytest.approx(1.0) and capped[0] == pytest.approx(0.2)
    np.testing.assert_allclose(capped[1:], 0.16)


def test_a_liar_among_few_clients_with_spread_values_is_bounded_by_the_guard():
    plain = client_weights([-250.0, 310.0, 1e9], [5000] * 3, 0.1)
    assert plain[-1] > 0.999
    guarded = client_weights([-250.0, 310.0, 1e9], [5000] * 3, 0.1, guard_band=3.0)
    assert guarded[-1] <= np.exp(6.0) * guarded[0] * (1 + 1e-9) and guarded[-1] < 1.0


def test_a_claimed_dataset_size_counts_as_at_most_ten_typical_clients():
    sizes = clip_sizes([300, 300, 1e12], 10.0)
    assert sizes.tolist() == [300, 300, 3000]
    assert clip_sizes([300, 1e12], 10.0).tolist() == [300, 3000]  # with two clients the smaller is the median


def test_an_infeasible_cap_is_a_config_error():
    with pytest.raises(ConfigError, match="max_client_weight"):
        load_config(None, ["task=pendulum", "client_mix={expert: 3, random: 3}", "max_client_weight=0.1"])


@pytest.mark.parametrize(
    "override",
    [
        "actor_temperature=.inf",
        "critic_temperature=.nan",
        "tau=1e400",
        "rounds=1e308",
        "hidden_sizes=100000,100000",
        "task=/abs/path",
        "task=../up",
        "client_mix={../x: 2}",
    ],
)
def test_non_finite_absurd_or_path_like_values_are_config_errors(override):
    with pytest.raises(ConfigError, match=override.split("=")[0]):
        load_config(None, [override])


# --- the strategy: names are not trusted, nor sizes the server knows ------------------------------------


def test_two_nodes_claiming_one_name_get_two_columns(tmp_path):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    first, second = reply("client-000", actor, critic, 1.0), reply("client-000", actor + 1, critic, 2.0)
    second[0].cid = "other-node"
    strategy.connected = {"client-000", "other-node"}  # both connected, as configure_fit saw them
    strategy.aggregate_fit(1, [first, second], [])
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == 2
    assert "policy_value/client-000" in row and row["policy_value/node-other-node"] == 2.0


def test_a_restarted_supernode_keeps_its_name_once_its_old_node_is_gone(tmp_path):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    strategy.connected = {"client-000"}
    strategy.aggregate_fit(1, [reply("client-000", actor, critic, 1.0)], [])
    restarted = reply("client-000", actor, critic, 1.0)
    restarted[0].cid = "new-node"
    strategy.connected = {"new-node"}
    strategy.aggregate_fit(2, [restarted], [])
    assert "policy_value/client-000" in strategy.server.recorder.rows[-1]


def test_a_reply_without_a_name_is_named_by_its_node(tmp_path):
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    proxy, fit_res = reply("x", actor, critic, 1.0)
    del fit_res.metrics["client-name"]
    strategy.aggregate_fit(1, [(proxy, fit_res)], [])
    assert "policy_value/node-x" in strategy.server.recorder.rows[-1]


def test_a_size_that_differs_from_the_partition_is_dropped(tmp_path):
    strategy = make_strategy(tmp_path)
    strategy.server.known_sizes = {"honest": 100, "liar": 100}
    actor, critic = initial_vectors(SPEC, 1)
    strategy.aggregate_fit(
        1, [reply("honest", actor, critic, 1.0, size=100), reply("liar", actor * 0, critic, 1.0, size=10**12)], []
    )
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == 1 and row["dropped_clients"] == "liar"


# --- failures that fail --------------------------------------------------------------------------------


def test_non_finite_weights_fail_the_run_with_a_summary_instead_of_a_nan_model(tmp_path):
    strategy = make_strategy(tmp_path, actor_temperature=1e308)
    actor, critic = initial_vectors(SPEC, 1)
    with pytest.raises(RunFailed, match="weights are not finite"):
        strategy.aggregate_fit(1, [reply("a", actor, critic, 10.0), reply("b", actor, critic, 20.0)], [])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and "actor_temperature" in summary["reason"]
    assert not (tmp_path / "policy.npz").exists()


def test_a_federation_no_client_contributed_to_fails(tmp_path):
    strategy = make_strategy(tmp_path, rounds=2, eval_episodes=1, final_eval_episodes=1)
    actor, critic = initial_vectors(SPEC, 1)
    broken = np.full_like(actor, np.nan)
    for server_round in (1, 2):
        strategy.aggregate_fit(server_round, [reply("a", broken, critic, 1.0)], [RuntimeError("lost")])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and "no round aggregated" in summary["reason"]
    assert not (tmp_path / "policy.npz").exists()


def test_the_cli_exits_non_zero_for_a_failed_run(tmp_path, capsys):
    run_dir = tmp_path / "run"
    write_resolved_config(run_dir, load_config(None, ["task=pendulum", "client_mix={expert: 1}", "rounds=1"]))
    (run_dir / "summary.json").write_text(json.dumps({"status": "failed", "rounds": 1, "reason": "nobody came"}))
    assert fedora_main(["run", "--resume", str(run_dir)]) == 1
    assert "the run failed after 1 rounds: nobody came" in capsys.readouterr().err


def test_the_summary_names_a_client_that_never_took_part(tmp_path):
    config = load_config(
        None,
        ["task=pendulum", "rounds=1", "hidden_sizes=8,8", "final_eval_episodes=1", "client_mix={expert: 1, random: 1}"],
    )
    spec = get_task("pendulum").model_spec(config.hidden_sizes)
    recorder = RunRecorder(tmp_path, config, (-1200.0, -150.0), {"client-000": "expert", "client-001": "random"})
    server = FederatedServer(config, get_task("pendulum"), spec, recorder, *initial_vectors(spec, 0))
    actor, critic = initial_vectors(spec, 1)
    line = server.complete_round(1, [to_report("client-000", actor, critic, spec)], ["client-001"], 1.0)
    assert "never took part: client-001" in line
    assert json.loads((tmp_path / "summary.json").read_text())["clients_never_used"] == ["client-001"]


def to_report(name, actor, critic, spec):
    from common.algorithm.report import ClientReport, LocalMetrics, LocalUpdate

    metrics = LocalMetrics(1.0, 0.0, 1.0, 1, 0.0, 0.0, 0.0, 1.0)
    return ClientReport(
        name, 100, LocalUpdate(actor, critic, metrics), spec.actor_fingerprint(), spec.critic_fingerprint()
    )


def test_unreadable_client_files_are_one_line_before_the_federation_starts(tmp_path, capsys):
    sets = [
        "task=pendulum",
        "client_mix={expert: 2}",
        "transitions_per_client=300",
        f"data_dir={tmp_path / 'd'}",
        f"output_dir={tmp_path / 'runs'}",
    ]
    partition = ensure_partition(load_config(None, sets), progress=lambda _: None)
    client_dataset_path(partition, 1).write_bytes(b"not a zip")
    assert fedora_main(["run", *[a for s in sets for a in ("--set", s)]]) == 2
    assert "client_001.npz: not a readable .npz dataset" in capsys.readouterr().err


def test_a_device_this_host_lacks_fails_before_a_run_directory_exists(tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("this host has CUDA")
    assert fedora_main(["run", "--set", "device=cuda", "--set", f"output_dir={tmp_path / 'runs'}"]) == 2
    assert "no CUDA device" in capsys.readouterr().err and not (tmp_path / "runs").exists()


def test_an_unknown_level_fails_before_a_run_directory_exists(tmp_path, capsys):
    assert fedora_main(["run", "--set", "client_mix={grandmaster: 2}", "--set", f"output_dir={tmp_path}/r"]) == 2
    assert "grandmaster" in capsys.readouterr().err and not (tmp_path / "r").exists()


# --- resume and run directories -----------------------------------------------------------------------


def test_a_run_checkpointed_but_not_summarised_after_its_last_round_finishes_on_resume(tmp_path):
    config = load_config(
        None,
        [
            "task=pendulum",
            "rounds=2",
            "hidden_sizes=8,8",
            "final_eval_episodes=1",
            "client_mix={expert: 1, random: 1}",
            f"data_dir={tmp_path / 'd'}",
        ],
    )
    run_dir = tmp_path / "run"
    config_file = write_resolved_config(run_dir, config)
    spec = get_task("pendulum").model_spec(config.hidden_sizes)
    recorder = RunRecorder(run_dir, config, (-1200.0, -150.0))
    FederatedServer(config, get_task("pendulum"), spec, recorder, *initial_vectors(spec, 0)).complete_round(
        1, [], [], 1.0
    )
    save_checkpoint(run_dir, 2, *initial_vectors(spec, 1), (spec.actor_fingerprint(), spec.critic_fingerprint()))
    recorder.rows.append({"round": 2, "actor_weight/client-000": 1.0})  # a round that aggregated, then a crash
    recorder._write_csv()
    context = Context(
        run_id=1,
        node_id=0,
        node_config={},
        state=RecordDict(),
        run_config={"config-file": str(config_file), "run-dir": str(run_dir)},
    )
    components = server_fn(context)
    assert components.config.num_rounds == 0
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "finished"
    assert (run_dir / "policy.npz").is_file()


def test_every_sampled_client_has_its_message_in_flight_at_once(tmp_path):
    """Flower's legacy server waits for replies in a thread pool sized by the host's CPUs (6 here): the
    ServerApp sizes it to the round, or a 10-client round on a 2-core server runs in two waves."""
    config = load_config(
        None,
        [
            "task=pendulum",
            "rounds=1",
            "hidden_sizes=8,8",
            "transitions_per_client=50",
            "client_mix={expert: 12}",
            "clients_per_round=11",
            f"data_dir={tmp_path / 'd'}",
        ],
    )
    run_dir = tmp_path / "run"
    context = Context(
        run_id=1,
        node_id=0,
        node_config={},
        state=RecordDict(),
        run_config={"config-file": str(write_resolved_config(run_dir, config)), "run-dir": str(run_dir)},
    )
    components = server_fn(context)
    assert components.server.max_workers == 11
    assert components.server.strategy.__class__.__name__ == "FedoraStrategy"


def test_resume_with_a_different_config_is_an_error(tmp_path, capsys):
    run_dir = tmp_path / "run"
    write_resolved_config(run_dir, load_config(None, ["rounds=3", f"data_dir={tmp_path}"]))
    assert fedora_main(["run", "--resume", str(run_dir), "--set", "rounds=9"]) == 2
    assert "in field(s) rounds;" in capsys.readouterr().err


def test_runs_started_in_the_same_second_get_their_own_directories(tmp_path):
    config = load_config(None, [f"output_dir={tmp_path}"])
    found: list[Path] = []
    threads = [threading.Thread(target=lambda: found.append(new_run_dir(config))) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(set(found)) == 4 and all(path.is_dir() for path in found)


def test_two_first_use_builds_of_one_partition_both_succeed(tmp_path):
    config = load_config(
        None, ["task=pendulum", "client_mix={expert: 2}", "transitions_per_client=200", f"data_dir={tmp_path}"]
    )
    results, errors = [], []

    def build() -> None:
        try:
            results.append(ensure_partition(config, progress=lambda _: None))
        except Exception as error:  # the assertion below shows it
            errors.append(error)

    threads = [threading.Thread(target=build) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors and len(set(results)) == 1
    assert json.loads((results[0] / "manifest.json").read_text())["num_clients"] == 2
    assert [p.name for p in results[0].parent.iterdir()] == [results[0].name]  # no staging left behind


# --- client state is scoped to its run ------------------------------------------------------------------


def client_round(tmp_path: Path, run_key: str, state: RecordDict, *server_settings: str, server_round: int = 1) -> int:
    """One real ClientApp message for ``server_round``; returns the rounds the state it saved has done."""
    config = load_config(
        None,
        [
            "task=pendulum",
            "local_epochs=1",
            "transitions_per_client=200",
            "client_mix={expert: 1}",
            "hidden_sizes=8,8",
            "batch_size=64",
            f"data_dir={tmp_path / 'data'}",
            *server_settings,
        ],
    )
    partition = ensure_partition(config, progress=lambda _: None)
    spec = ModelSpec(3, 1, 2.0, (8, 8))
    fit_ins = FitIns(
        ndarrays_to_parameters(list(initial_vectors(spec, 0))),
        {
            "experiment": to_json(config),
            "max-action": 2.0,
            "server-round": server_round,
            "obs-dim": 3,
            "action-dim": 1,
            "actor-fingerprint": spec.actor_fingerprint(),
            "critic-fingerprint": spec.critic_fingerprint(),
            "run-key": run_key,
        },
    )
    TaskIdentity.run_id, TaskIdentity.node_id, TaskIdentity.task_id = 1, 7, 1
    message = Message(content=fitins_to_recorddict(fit_ins, keep_input=True), dst_node_id=7, message_type="train")
    context = Context(
        run_id=1,
        node_id=7,
        state=state,
        run_config={},
        node_config={
            "dataset-path": str(client_dataset_path(partition, 0)),
            "client-name": "site-a",
            "state-dir": str(tmp_path / "state"),
        },
    )
    answer = client_app(message, context)
    assert not answer.has_error(), answer.error
    assert len(parameters_to_ndarrays(recorddict_to_fitres(answer.content, keep_input=True).parameters)) == 2
    saved = torch.load(ClientStateFiles(tmp_path / "state" / run_key, "site-a").path(server_round), weights_only=True)
    return int(saved["rounds_done"])


def test_a_cpu_client_trains_when_the_servers_config_says_cuda(tmp_path, monkeypatch):
    if torch.cuda.is_available():
        pytest.skip("this host has CUDA")
    monkeypatch.delenv("FEDORA_DEVICE", raising=False)
    monkeypatch.delenv("FEDORA_TORCH_THREADS", raising=False)
    assert client_round(tmp_path, "c" * 32, RecordDict(), "device=cuda", "torch_threads=7") == 1
    assert torch.get_num_threads() == 1  # the host's default, not the server's 7


def test_a_new_run_on_the_same_state_dir_starts_clean_and_a_resumed_one_continues(tmp_path):
    first, second = "a" * 32, "b" * 32
    assert client_round(tmp_path, first, RecordDict()) == 1
    # a restarted SuperNode (empty Context) continues
    assert client_round(tmp_path, first, RecordDict(), server_round=2) == 2
    assert client_round(tmp_path, second, RecordDict()) == 1  # another run never sees the first run's state


@pytest.mark.parametrize("restarted", [False, True], ids=["same-supernode", "restarted-supernode"])
def test_a_round_the_server_runs_again_starts_from_the_clients_state_before_it(tmp_path, restarted):
    """A server stopped after a client saved round 2, and before its checkpoint of round 2, resumes after
    round 1 and sends round 2 again: the client starts it from its round-1 state, in Context or on disk."""
    key, context = "d" * 32, RecordDict()
    assert [client_round(tmp_path, key, context, server_round=r) for r in (1, 2)] == [1, 2]
    again = RecordDict() if restarted else context
    assert client_round(tmp_path, key, again, server_round=2) == 2
    assert client_round(tmp_path, key, again, server_round=3) == 3
    assert sorted(ClientStateFiles(tmp_path / "state" / key, "site-a").saved_rounds()) == [2, 3]


# --- expected failures of every command are one line ----------------------------------------------------


def test_an_output_dir_that_cannot_hold_runs_is_one_line(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert fedora_main(["run", "--set", f"output_dir={tmp_path / 'file' / 'runs'}"]) == 2
    assert "field 'output_dir'" in capsys.readouterr().err


def test_inspecting_a_partition_built_on_first_use_works(tmp_path, capsys):
    config = load_config(
        None,
        ["task=pendulum", "client_mix={expert: 1, random: 1}", "transitions_per_client=200", f"data_dir={tmp_path}"],
    )
    partition = ensure_partition(config, progress=lambda _: None)
    assert fedora_main(["data", "inspect", str(partition)]) == 0
    shown = capsys.readouterr().out
    assert "2 clients" in shown and "level expert" in shown and "level random" in shown


@pytest.mark.parametrize("content", ["scalar", "empty"])
def test_hdf5_with_scalar_or_empty_fields_is_one_line(tmp_path, capsys, content):
    import h5py

    path = tmp_path / "d.hdf5"
    with h5py.File(path, "w") as file:
        for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            file[key] = 1.0 if content == "scalar" else np.zeros((0,))
    assert fedora_main(["data", "inspect", str(path)]) == 2
    assert f"is {'a scalar' if content == 'scalar' else 'empty'}" in capsys.readouterr().err


def test_a_size_that_is_not_a_number_is_one_line(tmp_path, capsys):
    assert (
        fedora_main(["data", "build", "Hopper-v5", "--spec", "random=1", "--size", "abc", "--out", str(tmp_path / "p")])
        == 2
    )
    assert "--size 'abc'" in capsys.readouterr().err


def test_bench_refuses_zero_threads(capsys):
    with pytest.raises(SystemExit) as exit_status:
        fedora_main(["bench", "--threads", "0"])
    assert exit_status.value.code == 2 and "0 is not >= 1" in capsys.readouterr().err


def test_debug_adds_the_traceback_and_version_names_the_package(capsys):
    assert fedora_main(["--debug", "run", "--set", "rounds=0"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err
    assert err.rstrip().splitlines()[-1] == "fedora: defaults + --set: field 'rounds' = 0; expected an integer >= 1"
    with pytest.raises(SystemExit) as exit_status:
        fedora_main(["--version"])
    assert exit_status.value.code == 0 and capsys.readouterr().out.startswith("fedora ")


def test_the_console_keeps_evaluated_rounds_warnings_and_the_end(tmp_path):
    import io

    from fedora_server.console import RunConsole

    stream = io.StringIO()
    console = RunConsole(3, tmp_path / "logs" / "flower.log", stream=stream)
    for raw in [
        "\x1b[92mINFO \x1b[0m:      [ROUND 1]",
        "\x1b[92mINFO \x1b[0m:      configure_fit: strategy sampled 2",
        "\x1b[92mINFO \x1b[0m:      round   1/3 | w_max 0.5 client-000 | clients 2 | 1.0s",
        "\x1b[93mWARNING \x1b[0m:   round 2: 1 client(s) failed or timed out: client-001 ()",
        "\x1b[93mWARNING \x1b[0m:   Since flwr 1.32, default simulated SuperNodes changed from 10 to 2.",
        "\x1b[92mINFO \x1b[0m:      round   3/3 | return 1.0  score 50.0 | clients 2 | 1.0s",
        "\x1b[92mINFO \x1b[0m:      final: return 1.0, normalized score 50.0 over 2 episodes",
    ]:
        console.line(raw)
    console.close()
    assert stream.getvalue().splitlines() == [
        "warning: round 2: 1 client(s) failed or timed out: client-001 ()",
        "round   3/3 | return 1.0  score 50.0 | clients 2 | 1.0s",
        "final: return 1.0, normalized score 50.0 over 2 episodes",
    ]
    assert "configure_fit" in (tmp_path / "logs" / "flower.log").read_text()


def test_every_command_line_option_says_what_it_does():
    import argparse

    from fedora_server.cli import build_parser

    silent = []

    def visit(parser: argparse.ArgumentParser, path: str) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    visit(sub, f"{path} {name}")
            elif not isinstance(action, (argparse._HelpAction, argparse._VersionAction)) and not action.help:
                silent.append(f"{path} {'/'.join(action.option_strings) or action.dest}")

    visit(build_parser(), "fedora")
    assert not silent, silent


def test_a_resumed_runs_clock_goes_on_from_its_checkpointed_rounds(tmp_path):
    config = load_config(None, ["task=pendulum", "rounds=3", "client_mix={expert: 1}"])
    first = RunRecorder(tmp_path, config, (-1200.0, -150.0))
    for server_round in (1, 2, 3):
        first.record_round(server_round, None, None, 1.0)
    rows = read_metrics(tmp_path / "metrics.csv")
    rows[1]["elapsed_s"] = 500.0  # as if the first process had run 500 s by round 2, then stopped
    first.rows = rows
    first._write_csv()
    resumed = RunRecorder(tmp_path, config, (-1200.0, -150.0), resume_after=2)
    resumed.record_round(3, None, None, 1.0)
    assert [row["round"] for row in resumed.rows] == [1, 2, 3]
    assert 500.0 <= resumed.rows[-1]["elapsed_s"] < 560.0
    assert resumed.fail("stopped", 3)["wall_time_s"] >= 500.0
