"""The actor and the critic each travel as ONE flat float32 vector, tagged with a layout fingerprint.

Flower ships a list of arrays; FEDORA federates two models, so (as the paper's
appendix says) both are packed, and both ends check the fingerprint and length
before they trust a vector.
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch
from torch import nn

PACKING_VERSION = 1


class PackingError(ValueError):
    """A vector does not match the model layout it claims to be for."""


def layout_fingerprint(kind: str, obs_dim: int, action_dim: int, hidden_sizes: tuple[int, ...],
                       module: nn.Module) -> str:
    """Human-readable dims plus a short hash of every tensor's name and shape."""
    shapes = ";".join(f"{name}:{tuple(t.shape)}" for name, t in module.state_dict().items())
    digest = hashlib.sha256(shapes.encode()).hexdigest()[:12]
    hidden = "x".join(str(h) for h in hidden_sizes)
    return f"fedora-v{PACKING_VERSION}/{kind}/obs{obs_dim}/act{action_dim}/h{hidden}/{digest}"


def parameter_count(module: nn.Module) -> int:
    return sum(t.numel() for t in module.state_dict().values())


def pack(module: nn.Module) -> np.ndarray:
    """All of ``module``'s state (in state_dict order) as one float32 vector."""
    with torch.no_grad():
        flat = torch.cat([t.detach().reshape(-1).to(torch.float32) for t in module.state_dict().values()])
    return flat.cpu().numpy()


def unpack_into(module: nn.Module, vector: np.ndarray) -> None:
    """Copy ``vector`` into ``module`` in place; exact inverse of :func:`pack`."""
    vector = np.asarray(vector)
    expected = parameter_count(module)
    if vector.ndim != 1 or vector.shape[0] != expected:
        raise PackingError(f"vector has shape {vector.shape}, expected ({expected},) for this model")
    if vector.dtype != np.float32:
        raise PackingError(f"vector has dtype {vector.dtype}, expected float32")
    source = torch.from_numpy(vector)
    offset = 0
    with torch.no_grad():
        for tensor in module.state_dict().values():
            count = tensor.numel()
            tensor.copy_(source[offset : offset + count].view_as(tensor))
            offset += count


def check_vector(vector: np.ndarray, expected_length: int, fingerprint: str, expected_fingerprint: str) -> str | None:
    """Why ``vector`` cannot be used, or ``None`` if it can."""
    if fingerprint != expected_fingerprint:
        return f"layout fingerprint {fingerprint!r} differs from {expected_fingerprint!r}"
    if vector.ndim != 1 or vector.shape[0] != expected_length:
        return f"length {vector.shape} differs from ({expected_length},)"
    if vector.dtype != np.float32:
        return f"dtype {vector.dtype} is not float32"
    if not np.all(np.isfinite(vector)):
        return "contains NaN or Inf"
    return None
