"""Every seed a run derives from its experiment seed, in one place (layer 0: pure Python).

A run is reproducible from ``seed`` alone: each client, each evaluation and each built dataset
gets its own stream, and none of them depends on the order in which processes start.
"""

from __future__ import annotations

import hashlib
import zlib
from typing import Any

_PRIME = 1_000_003


def client_seed(experiment_seed: int, client: str) -> int:
    """The learner's torch seed for one client (its name, not its index: the same on every host)."""
    return experiment_seed * _PRIME + zlib.crc32(client.encode()) % _PRIME


def evaluation_seed(experiment_seed: int, server_round: int) -> int:
    """Environment seed of the first evaluation episode after ``server_round`` (episode k adds k)."""
    return experiment_seed * 7919 + server_round


def sampling_seed(experiment_seed: int) -> int:
    """The server's client-sampling generator."""
    return stable_seed("client-sampling", experiment_seed)


def stable_seed(*parts: Any) -> int:
    """A 32-bit seed from any tuple of reprs, stable across processes and Python versions."""
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:4], "little")
