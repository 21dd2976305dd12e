"""Flower ClientApp: one FEDORA client holding its private dataset.

The client learns the experiment (the algorithm and its hyper-parameters) from the server's fit
config, and everything about its own host from its SuperNode's ``node_config``, or else from its
environment; never from the server:

* ``dataset-path``: its dataset: an ``.npz`` file, a D4RL-style ``.hdf5`` file or a Minari dataset directory;
  or ``partition-id`` (simulation) with ``partition-dir`` /
  ``$FEDORA_PARTITION_DIR``, the directory of ``client_<id>.npz`` files on this host (task offline:
  the partition-id'th ``[name, path]`` of ``$FEDORA_CLIENT_DATASETS``);
* ``client-name``; ``state-dir`` (keeps its FEDORA state across SuperNode restarts, per run, as
  :mod:`common.runs.client_state` describes);
* ``device`` / ``$FEDORA_DEVICE`` (cpu, cuda or auto; default cpu) and ``torch-threads`` /
  ``$FEDORA_TORCH_THREADS`` (default 1);
* ``client-worker`` / ``$FEDORA_CLIENT_WORKER``: ``on`` (default) or ``off``. A deployed SuperNode starts a
  ``flwr-clientapp`` process per message; with ``on`` that process hands its fit to the SuperNode's client
  worker (:mod:`fedora_client.worker`, started on first use), so torch is imported once per SuperNode, not
  once per round. This module imports no torch for that reason: the learner loads only where it trains.
"""

from __future__ import annotations

import json
import os
import re
import time
from logging import INFO
from pathlib import Path

import numpy as np
from flwr.client import ClientApp, NumPyClient
from flwr.common import ConfigRecord, Context
from flwr.common.logger import log

from common.algorithm.report import CLIENT_NAME_RULE, is_usable_name, shown
from common.data.normalization import ObservationMoments
from common.data.partitions import client_dataset_path, client_name
from common.runs.client_state import ClientStateFiles, SavedState, state_for_round, states_to_keep
from fedora_client import LOADING_STARTED
from fedora_client.delegate import fit_in_worker, runs_one_message_per_process
from fedora_client.task import FitResult, FitTask

STATE_KEY = "fedora"
RUN_KEY = re.compile(r"[0-9a-f]{16,64}")  # the server's id of its run: names this run's state files
APP_LOADED = time.time()
start_up_reported = False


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
        self.name = str(
            self.node_config.get("client-name")
            or self.own_dataset()[0]
            or client_name(int(self.node_config.get("partition-id", 0)))
        )
        if not is_usable_name(self.name):  # the server would record this node as node-<id>
            raise ValueError(f"node config: client-name {shown(self.name)} is not usable (expected {CLIENT_NAME_RULE})")

    def get_properties(self, config: dict) -> dict:
        """The server orders clients by name when it samples them; before the first round of a run with
        state_normalization federated it also asks the count, sum and sum of squares of this client's
        observations per dimension (never a row of them)."""
        properties: dict = {"client-name": self.name}
        if config.get("observation-moments"):
            # imported here: only this one message of a run reads the dataset in the ClientApp's process
            from common.data.formats import load_source

            properties["observation-moments"] = ObservationMoments.of(load_source(str(self.dataset_path()))).to_npy()
        return properties

    def fit(self, parameters: list[np.ndarray], config: dict) -> tuple[list[np.ndarray], int, dict]:
        timings = process_start_up_once()
        run_key = str(config.get("run-key", ""))
        if RUN_KEY.fullmatch(run_key) is None:
            raise ValueError(f"{self.name}: the server's fit config has no valid 'run-key' ({run_key!r})")
        server_round = config.get("server-round")
        if not isinstance(server_round, int) or isinstance(server_round, bool) or server_round < 1:
            raise ValueError(f"{self.name}: the server's fit config has no valid 'server-round' ({server_round!r})")
        task = FitTask(
            self.name,
            parameters,
            dict(config),
            str(self.dataset_path()),
            self.saved_state(run_key, server_round),
            int(self.host_setting("torch-threads", "1")),
            self.host_setting("device", "cpu"),
        )
        result, where = self.run(task)
        self.save_state(SavedState(server_round, result.state), run_key)
        log(
            INFO,
            "%s%s: %s",
            self.name,
            where,
            ", ".join(f"{step} {seconds:.2f} s" for step, seconds in timings + result.timings),
        )
        return result.wire

    def run(self, task: FitTask) -> tuple[FitResult, str]:
        """In this SuperNode's client worker when this process lives for one message (and the node config
        does not say ``client-worker = off``); else here."""
        if runs_one_message_per_process() and self.host_setting("client-worker", "on") != "off":
            delegated = fit_in_worker(task)
            if delegated is not None:
                return delegated[0], f" (in client worker {delegated[1]})"
        started = time.time()
        from fedora_client.fit import run_fit  # torch and the learner: only in the process that trains

        imported = [("learner code imported", time.time() - started)]
        result = run_fit(task)
        return FitResult(result.wire, result.state, imported + result.timings), ""

    def host_setting(self, key: str, default: str) -> str:
        """A setting of this client's host: its node config, else ``$FEDORA_<KEY>``, else ``default``."""
        value = self.node_config.get(key) or os.environ.get("FEDORA_" + key.upper().replace("-", "_"))
        return str(value) if value else default

    def own_dataset(self) -> tuple[str, str]:
        """(name, path) of a simulated client of task offline: the partition-id'th of $FEDORA_CLIENT_DATASETS;
        ("", "") for any other client."""
        listed = os.environ.get("FEDORA_CLIENT_DATASETS")
        if not listed or "partition-id" not in self.node_config:
            return "", ""
        name, path = json.loads(listed)[int(self.node_config["partition-id"])]
        return str(name), str(path)

    def dataset_path(self) -> Path:
        if self.node_config.get("dataset-path"):
            return Path(str(self.node_config["dataset-path"])).expanduser()
        if self.own_dataset()[1]:
            return Path(self.own_dataset()[1])
        directory = self.host_setting("partition-dir", "")
        if not directory or "partition-id" not in self.node_config:
            raise ValueError(
                f"{self.name}: the node config names no dataset-path, nor a partition-id with a "
                "partition-dir (or $FEDORA_PARTITION_DIR)"
            )
        return client_dataset_path(Path(directory).expanduser(), int(self.node_config["partition-id"]))

    def saved_state(self, run_key: str, server_round: int) -> bytes | None:
        """The state this run's previous round left this client with: from Flower's Context.state, else from
        the state-dir files of this run (a restarted SuperNode, or a resumed run). Another run's state is
        never picked up, nor one made in ``server_round`` or later (a server resumed from an older
        checkpoint runs that round again, from where its first try started)."""
        kept = state_for_round(self.context_states(run_key), server_round)
        if kept is not None:
            return kept.payload
        files = self.state_files(run_key)
        saved = files.load(server_round) if files is not None else None
        if saved is None:
            return None
        log(INFO, "%s: resuming FEDORA state from %s", self.name, saved[0])
        return saved[1]

    def context_states(self, run_key: str) -> list[SavedState]:
        record = self.context.state.config_records.get(STATE_KEY)
        if record is None or record.get("run-key") != run_key:
            return []
        rounds, payloads = record.get("made-in-round"), record.get("learner")
        if not isinstance(rounds, list) or not isinstance(payloads, list):
            return []
        return [
            SavedState(made, payload)
            for made, payload in zip(rounds, payloads)
            if isinstance(made, int) and isinstance(payload, bytes)
        ]

    def save_state(self, state: SavedState, run_key: str) -> None:
        kept = states_to_keep(self.context_states(run_key), state)
        self.context.state.config_records[STATE_KEY] = ConfigRecord(
            {
                "run-key": run_key,
                "made-in-round": [saved.made_in_round for saved in kept],
                "learner": [saved.payload for saved in kept],
            }
        )
        files = self.state_files(run_key)
        if files is not None:
            files.save(state.made_in_round, state.payload)

    def state_files(self, run_key: str) -> ClientStateFiles | None:
        state_dir = self.node_config.get("state-dir")
        return ClientStateFiles(Path(str(state_dir)).expanduser() / run_key, self.name) if state_dir else None


def client_fn(context: Context):
    return FedoraClient(context).to_client()


app = ClientApp(client_fn=client_fn)
