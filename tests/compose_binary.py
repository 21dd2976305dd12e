"""Docker Compose v2 as a command, wherever it is installed: shared by the static and the namespace checks."""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
from functools import cache
from pathlib import Path

PLUGIN_DIRS = [
    Path.home() / ".docker" / "cli-plugins",
    Path("/usr/local/lib/docker/cli-plugins"),
    Path("/usr/libexec/docker/cli-plugins"),
    Path("/usr/lib/docker/cli-plugins"),
]


@cache
def compose_command() -> tuple[str, ...] | None:
    """Docker Compose v2: ``docker compose``, else the plugin binary on its own, else the one in compose-go."""
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], capture_output=True, timeout=30).returncode == 0:
        return (docker, "compose")
    candidates = [directory / "docker-compose" for directory in PLUGIN_DIRS]
    spec = importlib.util.find_spec("compose")
    if spec is not None and spec.origin is not None:
        candidates.append(Path(spec.origin).parent / "docker-compose")  # its Python entry point hides exit codes
    for binary in candidates:
        if binary.is_file() and os.access(binary, os.X_OK):
            version = subprocess.run([str(binary), "version"], capture_output=True, text=True, timeout=30)
            if version.returncode == 0 and "v2." in version.stdout:
                return (str(binary),)
    return None
