"""``engine: batched``: whole federations in one process, without Flower, for experiment sweeps on one machine.

The server's side is the Flower path's own (:class:`FederatedServer`: sampling, weights, averaging,
evaluation, recording, checkpoints, resume); the sampled clients of a round train as one
:class:`BatchedLearner`. Each client's learner state is kept as the Flower client keeps it,
``<run>/client-state/<run key>/<client>.round-<r>.pt`` (:mod:`common.runs.client_state`), so a resumed run
continues every client exactly, even one stopped after its clients saved a round and before its server
checkpointed it.
Several runs that share a model and an objective (the seeds of a grid cell, say) can train together:
:func:`run_batched_federations` stacks all their sampled clients into one learner each round.
"""

from __future__ import annotations

import io
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.algorithm.batched import BatchedLearner
from common.algorithm.device import (
    BF16_EMULATED,
    ThreadBudget,
    has_native_bf16,
    retain_freed_memory,
    training_device,
)
from common.algorithm.report import ClientReport, LocalUpdate
from common.data.normalization import ObservationMoments
from common.data.partitions import client_dataset_path, client_name
from common.data.transitions import load_npz
from common.runs.attacks import attacked_update
from common.runs.client_state import ClientStateFiles
from common.runs.config import ConfigError, ExperimentConfig, local_steps, objective
from common.runs.offline import load_client_datasets
from common.runs.recorder import DAMAGED_FILE_ERRORS
from common.runs.server import FederatedServer, RunFailed, sample_clients
from common.seeds import client_seed


@dataclass(frozen=True)
class BatchedRun:
    """One federation of a batched group: its resolved config, run directory, partition and progress lines."""

    config: ExperimentConfig
    run_dir: Path
    partition: Path
    progress: Callable[[str], None] = print


def run_batched_federation(
    config: ExperimentConfig, run_dir: Path, partition: Path, progress: Callable[[str], None] = print
) -> None:
    """Run (or resume) ``config`` in this process; the run directory ends as the Flower path's does."""
    run_batched_federations([BatchedRun(config, run_dir, partition, progress)])


def together_key(config: ExperimentConfig) -> tuple[Any, ...]:
    """What runs must share to train as one batched computation: the model, the local objective, the
    learning rates, the critic's federation and the arithmetic. Seeds, data, rounds and evaluation may differ."""
    return (
        config.task,
        tuple(config.hidden_sizes),
        objective(config),
        config.actor_lr,
        config.critic_lr,
        bool(config.federate_critic),
        config.precision,
        config.device,
        config.torch_threads,
        config.adaptive_threads,
        config.parallel_clients,
    )


class _Federation:
    """A run of a batched group: its server, clients' data and saved client state."""

    def __init__(self, run: BatchedRun) -> None:
        self.run, self.config = run, run.config
        self.server = FederatedServer.start(run.config, run.run_dir)
        if run.config.client_datasets:  # task offline: each client's own file, in its own format
            self.datasets = load_client_datasets(run.config)
            self.names = list(self.datasets)
        else:
            self.names = [client_name(index) for index in range(run.config.num_clients)]
            self.datasets = {
                name: load_npz(client_dataset_path(run.partition, index)) for index, name in enumerate(self.names)
            }
        if self.server.wants_observation_moments:  # what each client would report: the same check and pooling
            self.server.pool_observation_moments(
                {name: ObservationMoments.of(dataset).to_npy() for name, dataset in self.datasets.items()}
            )
        if self.server.normalization is not None:
            normalization = self.server.normalization
            self.datasets = {name: normalization.dataset(dataset) for name, dataset in self.datasets.items()}
        self.state_dir = run.run_dir / "client-state" / self.server.run_key
        self.failed = False

    @property
    def next_round(self) -> int:
        return self.server.completed_rounds + 1

    def state_files(self, name: str) -> ClientStateFiles:
        return ClientStateFiles(self.state_dir, name)

    def sampled(self) -> list[str]:
        return sample_clients(self.names, self.config.clients_per_round, self.config.seed, self.next_round)


def run_batched_federations(runs: Sequence[BatchedRun]) -> None:
    """Run (or resume) several federations as one computation: every round, each unfinished run samples its
    clients, all of them train as one :class:`BatchedLearner` (each from its own run's pi_fed and Q_fed), and
    each run's server completes its own round. A client's update depends only on its own state, data and
    federated vectors, so each run's numbers are those it has alone (to float rounding); its run directory
    ends as the Flower path's does. A run whose round fails stops (its failed summary is written), the
    others go on."""
    keys = {together_key(run.config) for run in runs}
    if len(keys) != 1:
        raise ValueError(f"runs trained together must share {together_key.__doc__}; got {len(keys)} kinds")
    first = runs[0].config
    threads = ThreadBudget(first.torch_threads * first.parallel_clients)  # the CPU budget a simulation uses
    retain_freed_memory()
    device = training_device(first.device)
    if first.precision == "bf16" and not has_native_bf16(device):
        runs[0].progress(BF16_EMULATED)
    federations = [federation for federation in map(_Federation, runs) if _needs_rounds(federation)]
    while federations:
        torch.set_num_threads(threads.threads() if first.adaptive_threads else threads.requested)
        started = time.monotonic()
        members = [(federation, name) for federation in federations for name in federation.sampled()]
        updates = _train_together(
            federations[0].server, members, device, threads.poll if first.adaptive_threads else None
        )
        round_wall_s = time.monotonic() - started
        for federation in federations:
            server = federation.server
            reports = [
                ClientReport(
                    name,
                    len(federation.datasets[name]),
                    attacked_update(
                        federation.config,
                        name,
                        federation.next_round,
                        update,
                        server.actor_vector,
                        server.critic_vector,
                    ),
                    *server.fingerprints,
                )
                for (owner, name), update in zip(members, updates)
                if owner is federation
            ]
            try:
                server_round = federation.next_round
                federation.run.progress(federation.server.complete_round(server_round, reports, [], round_wall_s))
                for report in reports:
                    federation.state_files(report.name).committed(server_round)
            except RunFailed as error:  # its failed summary is written; the other runs go on
                federation.run.progress(f"run failed: {error}")
                federation.failed = True
        federations = [f for f in federations if f.server.remaining_rounds and not f.failed]


def _needs_rounds(federation: _Federation) -> bool:
    """Whether the run has rounds left; a resumed run whose last round is done only gets its summary."""
    server, run = federation.server, federation.run
    if server.completed_rounds:
        run.progress(f"resuming {run.run_dir} after round {server.completed_rounds} of {federation.config.rounds}")
    if server.remaining_rounds == 0:
        if not (run.run_dir / "summary.json").is_file():
            run.progress(server.finish(server.completed_rounds))
        return False
    return True


def _train_together(
    server: FederatedServer,
    members: list[tuple[_Federation, str]],
    device: torch.device,
    thread_poll: Callable[[], int | None] | None,
) -> list[LocalUpdate]:
    """One round of every (run, client) member as one batched local update; states saved as each client's own."""
    config = members[0][0].config
    learner = BatchedLearner(
        server.spec,
        objective(config),
        [federation.datasets[name] for federation, name in members],
        config.actor_lr,
        config.critic_lr,
        device,
        [client_seed(federation.config.seed, name) for federation, name in members],
        states=[load_state(federation.state_files(name), federation.next_round) for federation, name in members],
        precision=config.precision,
        thread_poll=thread_poll,
    )
    actors = np.stack([federation.server.actor_vector for federation, _ in members])
    critics = (
        np.stack([federation.server.critic_vector for federation, _ in members]) if config.federate_critic else None
    )
    updates = learner.run_round(
        actors,
        critics,
        [local_steps(federation.config, len(federation.datasets[name])) for federation, name in members],
    )
    for index, (federation, name) in enumerate(members):
        buffer = io.BytesIO()
        torch.save(learner.state_dict(index), buffer)
        federation.state_files(name).save(federation.next_round, buffer.getvalue())
    return updates


def load_state(files: ClientStateFiles, server_round: int) -> dict[str, Any] | None:
    """The client's state for ``server_round``: the one its previous round made."""
    saved = files.load(server_round)
    if saved is None:
        return None
    path, payload = saved
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except DAMAGED_FILE_ERRORS as error:
        raise ConfigError(
            f"{path}: not a readable client state ({type(error).__name__}); restore it, or start a new run"
        ) from None
