"""What a client reports after one round: defined once, used by the learner, the client, the strategy and the recorder.

A report is the two packed vectors, |D_i| and the scalars of :class:`LocalMetrics`; never a
dataset row. On the wire (Flower's ``FitRes``) the vectors are the parameters, |D_i| is
``num_examples`` and every other field is one metrics entry whose key is the field's name
in kebab-case. Adding a metric is one new field of :class:`LocalMetrics`, set by the learner:
the wire, the server's checks and metrics.csv follow from it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields

import numpy as np

# A client's name becomes a metrics.csv column, a checkpoint key, a log word and (on its host) a file name.
CLIENT_NAME = re.compile(r"[A-Za-z0-9._-]{1,64}")
CLIENT_NAME_RULE = "1 to 64 of A-Z a-z 0-9 . _ -, not starting with 'node-'"
RESERVED_PREFIX = "node-"  # the server names a node without a usable name node-<id>


class ReportError(ValueError):
    """A reply that is not shaped like a client report; the message names the field."""


@dataclass(frozen=True)
class LocalMetrics:
    """The scalars a client measures in its round; the server records each as ``<field>/<client>``."""

    policy_value: float  # J_i = E_{s~D_i} Q_i,1(s, pi_i(s)) after training
    federated_policy_value: float  # J_i^fed = E_{s~D_i} Q_fed,1(s, pi_fed(s)) before training
    local_decay: float  # weight on L_local for the next round
    local_steps: int
    critic_loss: float
    actor_loss: float
    bc_loss: float  # mean ||pi(s) - a||^2, how far the policy is from the behaviour data
    dataset_mean_reward: float  # R_i = mean reward over D_i (what FEDORA_RAvg and FEDORA_RC weight by)


METRIC_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(LocalMetrics))
_METRIC_TYPES = {f.name: (int if f.type in (int, "int") else float) for f in fields(LocalMetrics)}


@dataclass(frozen=True)
class LocalUpdate:
    """The learner's result of one round: pi_i, Q_i and what it measured."""

    actor_vector: np.ndarray
    critic_vector: np.ndarray
    metrics: LocalMetrics


@dataclass(frozen=True)
class ClientReport:
    """One client's reply to one round, as it travels."""

    name: str
    dataset_size: int  # |D_i|
    update: LocalUpdate
    actor_fingerprint: str
    critic_fingerprint: str

    @property
    def metrics(self) -> LocalMetrics:
        return self.update.metrics

    def to_wire(self) -> tuple[list[np.ndarray], int, dict[str, bool | bytes | float | int | str]]:
        """(parameters, num_examples, metrics) of a Flower ``FitRes``."""
        metrics: dict[str, bool | bytes | float | int | str] = {
            "client-name": self.name,
            "actor-fingerprint": self.actor_fingerprint,
            "critic-fingerprint": self.critic_fingerprint,
        }
        metrics.update({wire_key(name): value for name, value in asdict(self.metrics).items()})
        return [self.update.actor_vector, self.update.critic_vector], self.dataset_size, metrics

    @classmethod
    def from_wire(cls, parameters: list[np.ndarray], num_examples: int, metrics: Mapping[str, object]) -> ClientReport:
        """The inverse of :meth:`to_wire`; raises :class:`ReportError` naming the first field that is wrong."""
        if len(parameters) != 2:
            raise ReportError(f"parameters: expected 2 vectors (actor, critic), got {len(parameters)}")
        values = {name: _number(metrics, name) for name in METRIC_FIELDS}
        return cls(
            name=claimed_name(metrics),
            dataset_size=_dataset_size(num_examples),
            update=LocalUpdate(parameters[0], parameters[1], LocalMetrics(**values)),  # type: ignore[arg-type]
            actor_fingerprint=_text(metrics, "actor-fingerprint"),
            critic_fingerprint=_text(metrics, "critic-fingerprint"),
        )


def claimed_name(metrics: Mapping[str, object]) -> str:
    """The name a reply claims; "" when it claims none (a missing name is the receiver's to give)."""
    name = metrics.get("client-name") if isinstance(metrics, Mapping) else None
    return name if isinstance(name, str) else ""


def is_usable_name(name: str) -> bool:
    return CLIENT_NAME.fullmatch(name) is not None and not name.startswith(RESERVED_PREFIX)


def shown(value: object, limit: int = 60) -> str:
    """A client-sent ``value`` as a log line or an error message may show it: repr-escaped (no newline or
    control character survives), cut to ``limit`` characters."""
    return _cut(repr(value), limit)


def one_line(text: str, limit: int = 300) -> str:
    """A message that may quote a client: escaped like a repr's inside, cut to ``limit`` characters."""
    return _cut(repr(text)[1:-1], limit)


def _cut(text: str, limit: int) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def wire_key(field_name: str) -> str:
    return field_name.replace("_", "-")


def _dataset_size(num_examples: object) -> int:
    """|D_i| as Flower sends it, an int64; whether it is positive and plausible is the server's check."""
    if isinstance(num_examples, bool) or not isinstance(num_examples, int) or abs(num_examples) >= 2**63:
        raise ReportError(f"num_examples = {shown(num_examples)} is not a 64-bit integer")
    return num_examples


def _text(metrics: Mapping[str, object], key: str) -> str:
    value = metrics.get(key)
    if not isinstance(value, str):
        raise ReportError(f"metrics: field '{key}' = {shown(value)} is not a string")
    return value


def _number(metrics: Mapping[str, object], name: str) -> float | int:
    key = wire_key(name)
    value = metrics.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ReportError(f"metrics: field '{key}' = {shown(value)} is not a number")
    if _METRIC_TYPES[name] is int and not float(value).is_integer():
        raise ReportError(f"metrics: field '{key}' = {shown(value)} is not an integer")
    return _METRIC_TYPES[name](value)  # finiteness is the server's check, so that it can name the client


def non_finite_metrics(metrics: LocalMetrics) -> list[str]:
    return [name for name, value in asdict(metrics).items() if not math.isfinite(value)]
