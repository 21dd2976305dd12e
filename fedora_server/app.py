"""Flower ServerApp: builds the FEDORA strategy from the run config.

Run-config keys (pyproject ``[tool.flwr.app.config]``): ``config-file`` (a
resolved experiment YAML; empty = the embedded default), ``overrides``
(``key=value`` pairs separated by ``;``) and ``run-dir`` (where outputs go;
empty = a new directory under the config's ``output_dir``). If ``run-dir``
holds a checkpoint, the run resumes after its last completed round.
"""

from __future__ import annotations

import logging
from logging import INFO
from pathlib import Path

from flwr.common import Context
from flwr.common.logger import log
from flwr.server import Server, ServerApp, ServerAppComponents, ServerConfig, SimpleClientManager

from common.runs.config import (
    ConfigError,
    ExperimentConfig,
    load_config,
    run_config_defaults,
    run_config_overrides,
)
from common.runs.recorder import write_resolved_config
from common.runs.rundir import new_run_dir
from common.runs.server import FederatedServer
from fedora_server.strategy import FedoraStrategy


def experiment_from_run_config(run_config: dict) -> ExperimentConfig:
    """config-file (or the embedded default), then every experiment key set in the run config, then the
    ';'-joined ``overrides``: validated by the same code as YAML and ``--set``."""
    config_file = str(run_config.get("config-file", "") or "") or None
    unknown = sorted(set(run_config) - set(run_config_defaults()) - {"config-file", "overrides", "run-dir"})
    if unknown:
        raise ConfigError(f"run config: unknown key(s) {', '.join(unknown)}")
    overrides = [item for item in str(run_config.get("overrides", "") or "").split(";") if item.strip()]
    return load_config(config_file, [*run_config_overrides(run_config), *overrides])


def show_server_warnings() -> None:
    """The server's own log (common/runs: dropped replies, uneven weights) through Flower's log handlers."""
    server_log = logging.getLogger("fedora")
    if not server_log.handlers:
        for handler in logging.getLogger("flwr").handlers:
            server_log.addHandler(handler)
        server_log.setLevel(logging.INFO)
        server_log.propagate = False


def server_fn(context: Context) -> ServerAppComponents:
    show_server_warnings()
    config = experiment_from_run_config(dict(context.run_config))
    if not config.federated:
        raise ConfigError(f"algorithm {config.algorithm!r} does not federate; run it with `fedora run` (no Flower)")
    run_dir = Path(str(context.run_config["run-dir"])) if context.run_config.get("run-dir") else new_run_dir(config)
    write_resolved_config(run_dir, config)
    server = FederatedServer.start(config, run_dir)
    if server.completed_rounds:
        log(INFO, "resuming %s after round %d of %d", run_dir, server.completed_rounds, config.rounds)
    if server.remaining_rounds == 0 and not (run_dir / "summary.json").is_file():
        log(INFO, "%s", server.finish(server.completed_rounds))  # the last round was checkpointed, not summarised
    log(
        INFO,
        "FEDORA run %s: task %s, algorithm %s, %d clients, %d per round, %d rounds",
        run_dir,
        config.task,
        config.algorithm,
        config.num_clients,
        config.clients_per_round,
        config.rounds,
    )
    flower_server = Server(client_manager=SimpleClientManager(), strategy=FedoraStrategy(server))
    # Flower's legacy server waits for each reply in a thread pool whose default size is the host's CPU count
    # + 4: on a 2-core server only 6 of a round's clients would have a message in flight, the rest a round later
    flower_server.set_max_workers(config.clients_per_round)
    return ServerAppComponents(
        server=flower_server,
        config=ServerConfig(num_rounds=server.remaining_rounds, round_timeout=config.round_timeout_s),
    )


app = ServerApp(server_fn=server_fn)
