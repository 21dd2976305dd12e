"""The actor and the critic each travel as ONE flat float32 vector, tagged with a layout fingerprint.

Flower ships a list of arrays; FEDORA federates two models, so (as the paper's
appendix says) both are packed, and both ends check the fingerprint and length
before they trust a vector.
"""

from __future__ import annotations

import hashlib
import io

import numpy as np
import torch
from numpy.lib.format import read_array_header_1_0, read_array_header_2_0, read_magic
from torch import nn

from common.algorithm.report import shown

PACKING_VERSION = 1


class PackingError(ValueError):
    """A vector does not match the model layout it claims to be for."""


def layout_fingerprint(
    kind: str, obs_dim: int, action_dim: int, hidden_sizes: tuple[int, ...], module: nn.Module
) -> str:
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


def vector_from_npy(blob: bytes, expected_length: int) -> np.ndarray:
    """A packed vector from the ``.npy`` bytes it travels as (Flower's encoding of an ndarray). The header's
    dtype, shape and size are checked against the model's before anything is allocated: a header declaring
    10^12 values over 16 bytes costs nothing. Raises :class:`PackingError` naming what differs."""
    stream = io.BytesIO(blob)
    shape, dtype = _npy_header(stream)
    if dtype != np.dtype("<f4"):
        raise PackingError(f"dtype {dtype.str} is not float32")
    if shape != (expected_length,):
        raise PackingError(f"shape {shape} differs from ({expected_length},)")
    payload = len(blob) - stream.tell()
    if payload != 4 * expected_length:
        raise PackingError(f"{payload} bytes of data after the header, expected {4 * expected_length}")
    return np.frombuffer(blob, dtype=np.float32, count=expected_length, offset=stream.tell())


def _npy_header(stream: io.BytesIO) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of the ``.npy`` header at the start of ``stream``, parsed without reading the data."""
    try:
        version = read_magic(stream)
    except ValueError as error:
        raise PackingError(f"not an .npy array ({error})") from None
    readers = {(1, 0): read_array_header_1_0, (2, 0): read_array_header_2_0}
    if version not in readers:
        raise PackingError(f".npy format version {version} is not 1.0 or 2.0")
    try:
        shape, _, dtype = readers[version](stream)
    except ValueError as error:  # numpy's words for a header that is not a dict of shape, order and dtype
        raise PackingError(f"unreadable .npy header ({error})") from None
    return shape, dtype


def check_vector(vector: np.ndarray, expected_length: int, fingerprint: str, expected_fingerprint: str) -> str | None:
    """Why ``vector`` cannot be used, or ``None`` if it can."""
    if fingerprint != expected_fingerprint:
        return f"layout fingerprint {shown(fingerprint)} differs from {expected_fingerprint!r}"
    if vector.ndim != 1 or vector.shape[0] != expected_length:
        return f"length {vector.shape} differs from ({expected_length},)"
    if vector.dtype != np.float32:
        return f"dtype {vector.dtype} is not float32"
    if not np.all(np.isfinite(vector)):
        return "contains NaN or Inf"
    return None
