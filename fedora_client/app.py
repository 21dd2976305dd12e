"""Flower ClientApp: one FEDORA client holding its private dataset.

The client learns the experiment (the algorithm and its hyper-parameters) from the server's fit
config, and everything about its own host from its SuperNode's ``node_config``, or else from its
environment; never from the server:

* ``dataset-path``: its ``.npz`` file; or ``partition-id`` (simulation) with ``partition-dir`` /
  ``$FEDORA_PARTITION_DIR``, the directory of ``client_<id>.npz`` files on this host;
* ``client-name``; ``state-dir`` (keeps its FEDORA state across SuperNode restarts, per run);
* ``device`` / ``$FEDORA_DEVICE`` (cpu, cuda or auto; default cpu) and ``torch-threads`` /
  ``$FEDORA_TORCH_THREADS`` (default 1).
"""

from __future__ import annotations

import os
import re
import time
from logging import INFO
from pathlib import Path

import numpy as np
import torch
from flwr.client import ClientApp, NumPyClient
from flwr.common import ConfigRecord, Context
from flwr.common.logger import log

from common.algorithm.device import training_device
from common.algorithm.learner import LocalLearner, ModelSpec
from common.algorithm.report import ClientReport
from common.data.partitions import client_dataset_path, client_name
from common.data.transitions import TransitionDataset, check_matches_model, load_npz
from common.files import write_with
from common.runs.config import (
    ExperimentConfig,
    from_json,
    local_steps,
    objective,
)
from common.seeds import client_seed
from fedora_client import LOADING_STARTED

STATE_KEY = "fedora"
RUN_KEY = re.compile(r"[0-9a-f]{16,64}")  # the server's id of its run: names this run's state files
APP_LOADED = time.time()
start_up_reported = False


class Clock:
    """Wall time of the steps of one fit, for the client's one log line about where its round went."""

    def __init__(self, steps: list[tuple[str, float]]) -> None:
        self.last = time.time()
        self.steps = steps

    def mark(self, step: str) -> None:
        now = time.time()
        self.steps.append((step, now - self.last))
        self.last = now

    def line(self) -> str:
        return ", ".join(f"{step} {seconds:.2f} s" for step, seconds in self.steps)


def process_start_up_once() -> list[tuple[str, float]]:
    """The process's start-up before its first fit: a deployed SuperNode's ClientApp process lives for one
    message, so it pays this every round; a simulation worker lives for many, and reports it once."""
    global start_up_reported
    if start_up_reported:
        return []
    start_up_reported = True
    return process_start_up() + [("app loaded to fit", time.time() - APP_LOADED)]


def process_start_up() -> list[tuple[str, float]]:
    """Seconds from this process's start to loading this app, and to the app loaded (Linux; else nothing)."""
    try:
        with open("/proc/self/stat") as stat, open("/proc/uptime") as uptime:
            started_ticks = float(stat.read().rsplit(")", 1)[1].split()[19])
            seconds_up = float(uptime.read().split()[0])
    except (OSError, IndexError, ValueError):
        return []
    started = time.time() - seconds_up + started_ticks / os.sysconf("SC_CLK_TCK")
    return [("process start to app loading", LOADING_STARTED - started), ("app imports", APP_LOADED - LOADING_STARTED)]


class FedoraClient(NumPyClient):
    """Rebuilt for every message: its learner state lives in ``Context.state`` (and ``state-dir``)."""

    def __init__(self, context: Context) -> None:
        self.context = context
        self.node_config = dict(context.node_config)
        self.name = str(self.node_config.get("client-name") or client_name(int(self.node_config.get("partition-id", 0))))

    def get_properties(self, config: dict) -> dict:
        """The server orders clients by name when it samples them."""
        return {"client-name": self.name}

    def fit(self, parameters: list[np.ndarray], config: dict) -> tuple[list[np.ndarray], int, dict]:
        clock = Clock(process_start_up_once())
        experiment = from_json(str(config["experiment"]))
        source = self.dataset_path()
        dataset = load_npz(source)
        check_matches_model(dataset, int(config["obs-dim"]), int(config["action-dim"]), str(source))
        run_key = str(config.get("run-key", ""))
        if RUN_KEY.fullmatch(run_key) is None:
            raise ValueError(f"{self.name}: the server's fit config has no valid 'run-key' ({run_key!r})")
        clock.mark("dataset")
        learner = self.restore_learner(experiment, dataset, float(config["max-action"]), run_key, clock)
        expected = (learner.spec.actor_fingerprint(), learner.spec.critic_fingerprint())
        if (config["actor-fingerprint"], config["critic-fingerprint"]) != expected:
            raise ValueError(f"{self.name}: server model layout {config['actor-fingerprint']}, "
                             f"{config['critic-fingerprint']} does not match this client's {expected}")
        federated_critic = parameters[1] if experiment.federate_critic else None
        steps = local_steps(experiment, len(dataset))
        update = learner.run_round(parameters[0], federated_critic, steps)
        clock.mark(f"round of {steps} local steps")
        self.save_learner(learner, run_key)
        clock.mark("state saved")
        log(INFO, "%s: %s", self.name, clock.line())
        return ClientReport(self.name, len(dataset), update, *expected).to_wire()

    def host_setting(self, key: str, default: str) -> str:
        """A setting of this client's host: its node config, else ``$FEDORA_<KEY>``, else ``default``."""
        value = self.node_config.get(key) or os.environ.get("FEDORA_" + key.upper().replace("-", "_"))
        return str(value) if value else default

    def dataset_path(self) -> Path:
        if self.node_config.get("dataset-path"):
            return Path(str(self.node_config["dataset-path"])).expanduser()
        directory = self.host_setting("partition-dir", "")
        if not directory or "partition-id" not in self.node_config:
            raise ValueError(f"{self.name}: the node config names no dataset-path, nor a partition-id with a "
                             "partition-dir (or $FEDORA_PARTITION_DIR)")
        return client_dataset_path(Path(directory).expanduser(), int(self.node_config["partition-id"]))

    def restore_learner(self, experiment: ExperimentConfig, dataset: TransitionDataset, max_action: float,
                        run_key: str, clock: Clock) -> LocalLearner:
        torch.set_num_threads(int(self.host_setting("torch-threads", "1")))
        spec = ModelSpec(dataset.obs_dim, dataset.action_dim, max_action, tuple(experiment.hidden_sizes))
        learner = LocalLearner(spec, objective(experiment), dataset, experiment.actor_lr, experiment.critic_lr,
                               training_device(self.host_setting("device", "cpu")), client_seed(experiment.seed, self.name))
        clock.mark("learner built")
        saved = self.saved_state(run_key)
        if saved is not None:
            learner.load_state_bytes(saved)
            clock.mark("state restored")
        return learner

    def saved_state(self, run_key: str) -> bytes | None:
        """This run's learner state: Flower's Context.state, else the state-dir file of this run (a restarted
        SuperNode, or a resumed run). Another run's state is never picked up."""
        record = self.context.state.config_records.get(STATE_KEY)
        if record is not None and record.get("run-key") == run_key:
            return bytes(record["learner"])
        path = self.state_path(run_key)
        if path is not None and path.is_file():
            log(INFO, "%s: resuming FEDORA state from %s", self.name, path)
            return path.read_bytes()
        return None

    def save_learner(self, learner: LocalLearner, run_key: str) -> None:
        payload = learner.state_bytes()
        self.context.state.config_records[STATE_KEY] = ConfigRecord({"learner": payload, "run-key": run_key})
        path = self.state_path(run_key)
        if path is not None:
            write_with(path, lambda stream: stream.write(payload))

    def state_path(self, run_key: str) -> Path | None:
        state_dir = self.node_config.get("state-dir")
        return Path(str(state_dir)).expanduser() / run_key / f"{self.name}.pt" if state_dir else None


def client_fn(context: Context):
    return FedoraClient(context).to_client()


app = ClientApp(client_fn=client_fn)
