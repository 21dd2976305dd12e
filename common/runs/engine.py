"""``engine: batched``: a whole federation in one process, without Flower, for experiment sweeps on one machine.

The server's side is the Flower path's own (:class:`FederatedServer`: sampling, weights, averaging,
evaluation, recording, checkpoints, resume); the sampled clients of a round train as one
:class:`BatchedLearner`. Each client's learner state is kept as the Flower client keeps it,
``<run>/client-state/<run key>/<client>.pt``, so a resumed run continues every client exactly.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.device import (
    BF16_EMULATED,
    has_native_bf16,
    retain_freed_memory,
    training_device,
)
from common.algorithm.report import ClientReport
from common.data.partitions import client_dataset_path, client_name
from common.data.transitions import load_npz
from common.files import write_with
from common.runs.config import ConfigError, ExperimentConfig, local_steps, objective
from common.runs.recorder import DAMAGED_FILE_ERRORS
from common.runs.server import FederatedServer, sample_clients
from common.seeds import client_seed


def run_batched_federation(config: ExperimentConfig, run_dir: Path, partition: Path,
                           progress: Callable[[str], None] = print) -> None:
    """Run (or resume) ``config`` in this process; the run directory ends as the Flower path's does."""
    torch.set_num_threads(config.torch_threads * config.parallel_clients)  # the CPU budget a simulation uses
    retain_freed_memory()
    server = FederatedServer.start(config, run_dir)
    if server.completed_rounds:
        progress(f"resuming {run_dir} after round {server.completed_rounds} of {config.rounds}")
    if server.remaining_rounds == 0:
        if not (run_dir / "summary.json").is_file():
            progress(server.finish(server.completed_rounds))
        return
    device = training_device(config.device)
    if config.precision == "bf16" and not has_native_bf16(device):
        progress(BF16_EMULATED)
    names = [client_name(index) for index in range(config.num_clients)]
    datasets = {name: load_npz(client_dataset_path(partition, index)) for index, name in enumerate(names)}
    state_dir = run_dir / "client-state" / server.run_key
    for server_round in range(server.completed_rounds + 1, config.rounds + 1):
        started = time.monotonic()
        chosen = sample_clients(names, config.clients_per_round, config.seed, server_round)
        learner = BatchedLearner(server.spec, objective(config), [datasets[n] for n in chosen], config.actor_lr,
                                 config.critic_lr, device, [client_seed(config.seed, n) for n in chosen],
                                 states=[load_state(state_dir / f"{n}.pt") for n in chosen],
                                 precision=config.precision)
        federated_critic = server.critic_vector if config.federate_critic else None
        updates = learner.run_round(server.actor_vector, federated_critic,
                                    [local_steps(config, len(datasets[n])) for n in chosen])
        for index, name in enumerate(chosen):
            save_state(state_dir / f"{name}.pt", learner.state_dict(index))
        reports = [ClientReport(name, len(datasets[name]), update, *server.fingerprints)
                   for name, update in zip(chosen, updates)]
        progress(server.complete_round(server_round, reports, [], time.monotonic() - started))


def load_state(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except DAMAGED_FILE_ERRORS as error:
        raise ConfigError(f"{path}: not a readable client state ({type(error).__name__}); restore it, or start "
                          "a new run") from None


def save_state(path: Path, state: dict[str, Any]) -> None:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    write_with(path, lambda stream: stream.write(buffer.getvalue()))
