"""The image built and the compose federations run on a real Docker engine: docker/compose-smoke.sh
(``make compose-smoke``), which starts a private dockerd, builds the image with the classic builder,
checks that no secret went into it, runs an insecure and a TLS federation with a SuperNode crash,
and stops everything it started. 3-5 minutes with its cached engine data and wheelhouse, about
10 the first time on a machine (Debian packages, a debootstrap base image, the wheels, the build).

Skipped, with the script's one-line reason, only where a Docker engine cannot run at all.
Deselect it with ``-m "not slow"``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
SMOKE_S = 1800
CLEANUP_S = 180
CANNOT_RUN = 77  # compose-smoke.sh: no Docker engine can run here


@pytest.mark.slow
@pytest.mark.xdist_group("heavy")  # on one worker with tests/test_faults.py, never beside it
def test_compose_smoke_builds_the_image_and_federates_through_a_supernode_crash():
    # Its own process group, so a timeout can stop the script and its children: the script then stops
    # its compose project and dockerd (by pid) before it exits.
    smoke = subprocess.Popen(
        ["bash", str(REPO_ROOT / "docker" / "compose-smoke.sh")],
        cwd=REPO_ROOT,
        env={**os.environ, "PYTHON": sys.executable},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = smoke.communicate(timeout=SMOKE_S)
    except subprocess.TimeoutExpired:
        os.killpg(smoke.pid, signal.SIGTERM)
        stdout, stderr = smoke.communicate(timeout=CLEANUP_S)
        pytest.fail(f"compose-smoke.sh ran past {SMOKE_S} s and was stopped:\n{stdout[-6000:]}\n{stderr[-6000:]}")
    result = subprocess.CompletedProcess(smoke.args, smoke.returncode, stdout, stderr)
    if result.returncode == CANNOT_RUN:
        pytest.skip(result.stderr.strip().splitlines()[-1])
    assert result.returncode == 0, (
        f"compose-smoke.sh exited {result.returncode}:\n{result.stdout[-6000:]}\n{result.stderr[-6000:]}"
    )
    # Round 2 either drops the killed client or, when Docker had it back within the timeout, uses it.
    for steps in (
        ("image check: no .git",),
        ("insecure run finished",),
        ("named as dropped in round 2", "client-001 took part in it"),
        ("restarted by Docker",),
        ("took part again",),
        ("passed",),
    ):
        assert any(step in result.stdout for step in steps), (
            f"compose-smoke.sh passed without {steps}:\n{result.stdout}"
        )
