"""Atomic file and directory writes: stage beside the target, then rename. Layer 0: imports nothing of the project."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Yield a stream whose contents replace ``path`` only if the block finishes without error."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, mode) as stream:
            yield stream
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def write_json(path: str | Path, payload: Any) -> None:
    with atomic_open(path, "w") as stream:
        json.dump(payload, stream, indent=2, sort_keys=True)
        stream.write("\n")


def write_with(path: str | Path, writer: Callable[[IO[bytes]], object]) -> None:
    """Atomically write ``path`` with ``writer(stream)``, e.g. ``torch.save`` or ``np.savez``."""
    with atomic_open(path, "wb") as stream:
        writer(stream)


@contextmanager
def staged_directory(final: str | Path, replace: bool = False) -> Iterator[Path]:
    """Yield an empty staging directory beside ``final``; when the block succeeds it is renamed to ``final``.

    A crash half-way leaves no directory that looks finished. If ``final`` already exists it is kept
    (and the staged copy dropped) unless ``replace``, so two concurrent builders of the same directory
    both end with one complete copy.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.staging-"))
    try:
        yield staging
        if final.exists() and replace:
            trash = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.trash-"))
            os.replace(final, trash / "old")
            try:
                os.replace(staging, final)
            except BaseException:
                os.replace(trash / "old", final)  # keep the old copy rather than none
                raise
            finally:
                shutil.rmtree(trash, ignore_errors=True)
        else:
            try:
                os.replace(staging, final)
            except OSError:
                if not final.is_dir():  # a concurrent twin finished first: its copy stands
                    raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
