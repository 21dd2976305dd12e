"""One FEDORA client round on this host: dataset, learner, saved state, K local steps, report."""

from __future__ import annotations

import time

import torch

from common.algorithm.device import training_device
from common.algorithm.learner import LocalLearner, ModelSpec
from common.algorithm.report import ClientReport
from common.data.formats import load_source
from common.data.normalization import MomentsError, StateNormalization
from common.data.transitions import TransitionDataset, check_matches_model
from common.runs.attacks import attacked_update
from common.runs.config import from_json, local_steps, objective
from common.runs.offline import check_client_dataset
from common.seeds import client_seed
from common.tasks.offline import OFFLINE
from fedora_client.task import FitResult, FitTask


class Clock:
    """Wall time of the steps of one fit, for the client's one log line about where its round went."""

    def __init__(self) -> None:
        self.last = time.time()
        self.steps: list[tuple[str, float]] = []

    def mark(self, step: str) -> None:
        now = time.time()
        self.steps.append((step, now - self.last))
        self.last = now


def run_fit(task: FitTask) -> FitResult:
    clock = Clock()
    experiment = from_json(str(task.config["experiment"]))
    dataset = load_source(task.dataset_path)  # .npz, D4RL HDF5 or a Minari dataset directory
    check_matches_model(dataset, int(task.config["obs-dim"]), int(task.config["action-dim"]), task.dataset_path)
    if experiment.state_normalization == "federated":
        dataset = normalized(dataset, task.config, task.name)
    clock.mark("dataset")
    torch.set_num_threads(task.torch_threads)
    spec = model_spec(task.config, dataset, tuple(experiment.hidden_sizes))
    if experiment.task == OFFLINE:  # the user's own data: every action within the run's bounds
        check_client_dataset(dataset, task.dataset_path, spec.obs_dim, *spec.bounds)
    expected = (spec.actor_fingerprint(), spec.critic_fingerprint())
    if (task.config["actor-fingerprint"], task.config["critic-fingerprint"]) != expected:
        raise ValueError(
            f"{task.name}: server model layout {task.config['actor-fingerprint']}, "
            f"{task.config['critic-fingerprint']} does not match this client's {expected}"
        )
    learner = LocalLearner(
        spec,
        objective(experiment),
        dataset,
        experiment.actor_lr,
        experiment.critic_lr,
        training_device(task.device),
        client_seed(experiment.seed, task.name),
    )
    clock.mark("learner built")
    if task.saved_state is not None:
        learner.load_state_bytes(task.saved_state)
        clock.mark("state restored")
    federated_critic = task.parameters[1] if experiment.federate_critic else None
    steps = local_steps(experiment, len(dataset))
    update = learner.run_round(task.parameters[0], federated_critic, steps)
    clock.mark(f"round of {steps} local steps")
    # an experiment's simulated attacker poisons its reply here, where the reply is made
    update = attacked_update(
        experiment, task.name, int(task.config["server-round"]), update, task.parameters[0], task.parameters[1]
    )
    state = learner.state_bytes()
    clock.mark("state serialized")
    report = ClientReport(task.name, len(dataset), update, *expected)
    return FitResult(report.to_wire(), state, clock.steps)


def normalized(dataset: TransitionDataset, config: dict, name: str) -> TransitionDataset:
    """The dataset in the server's normalized states: (s - mean) / std on observations and next observations."""
    try:
        normalization = StateNormalization.from_wire(
            config.get("observation-mean"), config.get("observation-std"), dataset.obs_dim
        )
    except MomentsError as error:
        raise ValueError(f"{name}: the server's fit config: {error}") from None
    return normalization.dataset(dataset)


def model_spec(config: dict, dataset: TransitionDataset, hidden_sizes: tuple[int, ...]) -> ModelSpec:
    """The server's model: its per-dimension bounds when it sends them, else its one symmetric bound."""
    if "action-low" in config:
        low, high = ([float(v) for v in str(config[key]).split(",")] for key in ("action-low", "action-high"))
        return ModelSpec.bounded(dataset.obs_dim, low, high, hidden_sizes)
    return ModelSpec(dataset.obs_dim, dataset.action_dim, float(config["max-action"]), hidden_sizes)
