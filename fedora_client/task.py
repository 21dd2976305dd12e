"""One fit as plain data: what the Flower shell hands to the learner (in its own process or a client worker's)
and what comes back. No torch here: a ClientApp process that delegates its fit never imports it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class FitTask:
    """Everything one round's local update needs, resolved on the client's host."""

    name: str  # the client's name
    parameters: list[np.ndarray]  # [pi_fed, Q_fed] as packed vectors
    config: dict  # the server's fit config (experiment JSON, run key, fingerprints, model sizes)
    dataset_path: str
    saved_state: bytes | None  # this run's learner state from the last round, if any
    torch_threads: int
    device: str


@dataclass(frozen=True)
class FitResult:
    wire: tuple[list[np.ndarray], int, dict]  # ClientReport.to_wire(): (parameters, num_examples, metrics)
    state: bytes  # the learner state to keep for the next round
    timings: list[tuple[str, float]] = field(default_factory=list)  # (step, seconds) for the fit's log line


class FitFailed(RuntimeError):
    """The fit raised in a client worker; the message is the worker's exception, named by its type."""
