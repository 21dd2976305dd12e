"""What made a cached dataset, partition or measurement: its key, stored beside it and compared on reuse.

A key is a JSON-able dict of everything the cached bytes depend on (a behaviour policy's file hash, level,
action noise, seed, environment id, simulator versions ...). A cache whose stored key differs from the one the
caller would build with is stale: it is rebuilt, or refused with :func:`describe_difference`'s one line,
never silently reused.
"""

from __future__ import annotations

import hashlib
import json
from importlib import metadata
from pathlib import Path
from typing import Any

from common.data.transitions import DatasetError

PROVENANCE_FILE = "provenance.json"  # beside a cached dataset's files
# The libraries whose versions change what an environment returns (the physics and the env's code).
SIMULATOR_PACKAGES = ("gymnasium", "mujoco")


def read_provenance(directory: str | Path) -> dict | None:
    """The key stored in ``directory``'s :data:`PROVENANCE_FILE` (None: none stored, or unreadable)."""
    path = Path(directory) / PROVENANCE_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
    except OSError as error:
        raise DatasetError(f"{path}: cannot read it to hash ({error.strerror})") from None
    return digest.hexdigest()


def files_sha256(paths: list[Path]) -> str:
    """One hash over several files' names and contents, in the order given."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(Path(path).name.encode() + b"\0" + file_sha256(path).encode() + b"\0")
    return digest.hexdigest()


def simulator_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {}
    for name in SIMULATOR_PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _flatten(key: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(key, dict):
        flat: dict[str, Any] = {}
        for name, value in key.items():
            flat.update(_flatten(value, f"{prefix}{name}."))
        return flat
    return {prefix.rstrip("."): key}


def _short(value: Any) -> str:
    if value is _MISSING:
        return "(none)"
    text = repr(value)
    return text if len(text) <= 24 else text[:20] + "...'"


_MISSING = object()


def describe_difference(stored: dict | None, wanted: dict) -> str | None:
    """None when ``stored`` is ``wanted``; else one line naming each differing field (dotted path) with the
    cached and the wanted value."""
    if stored is None:
        return "it records no provenance (built before caches were keyed)"
    have, want = (_flatten(json.loads(json.dumps(key))) for key in (stored, wanted))  # as stored: tuples are lists
    differences = [
        f"{name} {_short(have.get(name, _MISSING))} cached, {_short(want.get(name, _MISSING))} wanted"
        for name in sorted(set(have) | set(want))
        if have.get(name, _MISSING) != want.get(name, _MISSING)
    ]
    return "; ".join(differences) or None
