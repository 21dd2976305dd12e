"""A package of the user's own registers a Task through the entry-point group fedora.tasks, installed in a fresh
venv; `fedora tasks` lists it and `fedora run` runs it."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

PLUGIN = """
from dataclasses import dataclass

import numpy as np

from common.tasks.base import Task


class Uniform:
    def __init__(self, rng):
        self.rng = rng

    def reset(self):
        pass

    def __call__(self, observation):
        return self.rng.uniform(-2.0, 2.0, size=1).astype(np.float32)


@dataclass(frozen=True)
class Swing(Task):
    def make_behaviour(self, level, rng):
        return Uniform(rng)


SWING = Swing("swing", "Pendulum-v1", ("random", "noisy"), expert_level="noisy", random_level="random",
              reference_episodes=2)
"""


@pytest.mark.slow
def test_a_plugin_package_registers_a_task_that_fedora_lists_and_runs(tmp_path):
    package = tmp_path / "swing-plugin"
    (package / "swing_plugin").mkdir(parents=True)
    (package / "swing_plugin" / "__init__.py").write_text(PLUGIN)
    (package / "pyproject.toml").write_text(
        textwrap.dedent("""
        [build-system]
        requires = ["setuptools>=61"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "swing-plugin"
        version = "0.1"

        [project.entry-points."fedora.tasks"]
        swing = "swing_plugin:SWING"
        """)
    )
    venv = tmp_path / "venv"
    # without pip (and its old setuptools): this environment's pip installs into it, building with our setuptools
    subprocess.run(
        [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], check=True, timeout=120
    )
    python = str(venv / "bin" / "python")
    # --system-site-packages reaches the base interpreter's packages, not this venv's: a .pth file adds ours
    # (torch, flwr, ...) beneath the fresh venv's own, so only the plugin is installed there
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    (Path(purelib) / "fedora-test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    install = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            python,
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
            str(package),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert install.returncode == 0, install.stdout[-2000:] + install.stderr[-2000:]
    env = dict(os.environ, PYTHONPATH=str(REPO), FEDORA_DATA_DIR=str(tmp_path / "data"))
    listed = subprocess.run(
        [python, "-m", "fedora_server.cli", "tasks"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert listed.returncode == 0, listed.stderr
    assert "swing" in listed.stdout and "swing_plugin:SWING" in listed.stdout
    run = subprocess.run(
        [
            python,
            "-m",
            "fedora_server.cli",
            "run",
            "--set",
            "task=swing",
            "--set",
            "client_mix={random: 1, noisy: 1}",
            "--set",
            "transitions_per_client=200",
            "--set",
            "rounds=1",
            "--set",
            "local_epochs=1",
            "--set",
            "hidden_sizes=16,16",
            "--set",
            "engine=batched",
            "--set",
            "final_eval_episodes=1",
            "--set",
            "batch_size=64",
            "--set",
            f"output_dir={tmp_path / 'runs'}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "fedora on swing" in run.stdout
    # without the plugin the same name is refused, naming the installed tasks
    plain = subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", "run", "--set", "task=swing"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert plain.returncode == 2 and "'task' = 'swing'" in plain.stderr
