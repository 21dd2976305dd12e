"""A SuperNode's client worker runs a ClientApp's fit exactly as the ClientApp's own process would, and
ends with its SuperNode's process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from common.algorithm.learner import ModelSpec, initial_vectors
from common.data.transitions import save_npz
from common.runs.benchmark import synthetic_dataset
from common.runs.config import ExperimentConfig, resolve, to_json
from fedora_client.delegate import fit_in_worker, worker_files
from fedora_client.fit import run_fit
from fedora_client.task import FitFailed, FitTask

SPEC = ModelSpec(obs_dim=5, action_dim=2, max_action=1.0, hidden_sizes=(32, 32))


def fit_task(tmp_path, saved_state: bytes | None = None, **config_changes) -> FitTask:
    experiment = resolve(ExperimentConfig(algorithm="fedora", batch_size=32, local_epochs=1, hidden_sizes=(32, 32)))
    path = tmp_path / "client_0.npz"
    if not path.is_file():
        save_npz(synthetic_dataset(200, SPEC.obs_dim, SPEC.action_dim), path)
    config = {
        "experiment": to_json(experiment),
        "run-key": "0123456789abcdef",
        "server-round": 1,
        "obs-dim": SPEC.obs_dim,
        "action-dim": SPEC.action_dim,
        "max-action": SPEC.max_action,
        "actor-fingerprint": SPEC.actor_fingerprint(),
        "critic-fingerprint": SPEC.critic_fingerprint(),
    }
    config.update(config_changes)
    return FitTask("client-000", list(initial_vectors(SPEC, seed=3)), config, str(path), saved_state, 1, "cpu")


def gone(pid: int, within_s: float) -> bool:
    """Whether ``pid`` exits within ``within_s``; here the worker is this process's child (a ClientApp process
    would have exited and left it to init), so it is reaped here."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            return True
        time.sleep(0.1)
    return False


@pytest.fixture
def supernode():
    """A stand-in for the SuperNode's process the worker watches."""
    process = subprocess.Popen(["sleep", "300"])
    yield process
    process.kill()
    process.wait()


def test_a_worker_fits_as_this_process_would_and_ends_with_its_supernode(tmp_path, supernode):
    task = fit_task(tmp_path)
    here = run_fit(task)
    delegated = fit_in_worker(task, supernode.pid)
    assert delegated is not None
    result, worker = delegated
    assert worker != os.getpid()
    for mine, theirs in zip(result.wire[0], here.wire[0]):
        np.testing.assert_array_equal(mine, theirs)
    assert result.wire[1:] == here.wire[1:] and result.state == here.state
    # the next round from the saved state, in the same worker
    again, same_worker = fit_in_worker(fit_task(tmp_path, result.state), supernode.pid)
    assert same_worker == worker and again.wire[2]["local-steps"] == here.wire[2]["local-steps"]
    assert not np.array_equal(again.wire[0][0], result.wire[0][0])
    supernode.kill()
    supernode.wait()
    assert gone(worker, within_s=10), "the worker outlived its SuperNode's process"
    files = worker_files(supernode.pid)
    assert not files["socket"].exists() and not files["key"].exists()
    assert f"exiting: process {supernode.pid} is gone" in files["log"].read_text()


def test_a_terminated_worker_takes_its_socket_and_key_along(tmp_path, supernode):
    _, worker = fit_in_worker(fit_task(tmp_path), supernode.pid)
    os.kill(worker, signal.SIGTERM)  # as `fedora run --processes` ends everything it started
    assert gone(worker, within_s=10)
    files = worker_files(supernode.pid)
    assert not files["socket"].exists() and not files["key"].exists()


def test_a_fit_error_in_the_worker_is_the_clientapps_error(tmp_path, supernode):
    with pytest.raises(FitFailed, match="ValueError: client-000: server model layout"):
        fit_in_worker(fit_task(tmp_path, **{"actor-fingerprint": "other"}), supernode.pid)


def test_a_killed_worker_is_replaced(tmp_path, supernode):
    task = fit_task(tmp_path)
    _, first = fit_in_worker(task, supernode.pid)
    os.kill(first, signal.SIGKILL)
    assert gone(first, within_s=10)
    result, second = fit_in_worker(task, supernode.pid)
    assert second != first
    np.testing.assert_array_equal(result.wire[0][0], run_fit(task).wire[0][0])


def test_the_clientapp_imports_no_torch():
    """What every deployed ClientApp process pays before its fit: the learner is the worker's to import."""
    probe = (
        "import sys, fedora_client.app; print(sorted(m for m in ('torch', 'common.runs.config') if m in sys.modules))"
    )
    assert (
        subprocess.run(
            [sys.executable, "-c", probe],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent.parent,
        ).stdout.strip()
        == "[]"
    )


def test_a_worker_that_cannot_start_leaves_the_fit_to_this_process(tmp_path, supernode, monkeypatch):
    monkeypatch.setattr(sys, "executable", "/bin/false")  # the worker's interpreter exits at once
    started = time.monotonic()
    assert fit_in_worker(fit_task(tmp_path), supernode.pid) is None
    assert time.monotonic() - started < 10  # noticed when it exited, not after the start timeout
