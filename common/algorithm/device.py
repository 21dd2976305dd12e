"""Device selection shared by clients, the server's evaluator and the benchmark."""

from __future__ import annotations

import torch


class DeviceError(ValueError):
    """The requested device is not on this host."""


def training_device(requested: str) -> torch.device:
    """``auto`` takes CUDA when present; asking for ``cuda`` without one is an error, not a silent fallback."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested == "cuda" and not torch.cuda.is_available():
        raise DeviceError("config field 'device' = 'cuda' but no CUDA device is available; use 'cpu' or 'auto'")
    return torch.device(requested)
