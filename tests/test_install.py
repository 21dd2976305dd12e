"""The package works installed, not only from a checkout: `pip install .` (not editable) into a fresh venv,
then `fedora` from an empty directory finds its configs and behaviour policies as package data and writes its
run under that directory."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

# one pytest worker: its tests share the installed venv
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_install")]

REPO = Path(__file__).resolve().parent.parent
TORCH = os.environ.get("TORCH", "torch==2.13.0")  # as the Makefile: an open range pulls a CUDA build
INSTALL_TIMEOUT_S = 900


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the project installed from a copy of the tracked files (never this checkout)."""
    root = tmp_path_factory.mktemp("install")
    source = root / "source"
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    for name in filter(None, tracked.decode().split("\0")):
        if (REPO / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / name, source / name)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    # --no-compile: byte-compiling every installed module (torch's thousands) took half the install here
    # (138 -> 68 s); Python compiles what the tests import, on import.
    pip = [
        str(venv / "bin" / "python"),
        "-m",
        "pip",
        "install",
        "--quiet",
        "--disable-pip-version-check",
        "--no-compile",
    ]
    for target in (TORCH, str(source)):
        step = subprocess.run([*pip, target], capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S)
        assert step.returncode == 0, f"pip install {target} failed:\n{step.stdout[-3000:]}\n{step.stderr[-3000:]}"
    shutil.rmtree(source)  # nothing may still be read from the source tree
    return venv


def run(venv: Path, cwd: Path, *arguments: str, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(FEDORA_DATA_DIR=str(cwd / "data"), PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    return subprocess.run(
        [str(venv / "bin" / "fedora"), *arguments], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout
    )


def test_installed_package_runs_a_federation_from_an_empty_directory(installed, tmp_path):
    process = run(
        installed,
        tmp_path,
        "run",
        "pendulum",
        "--set",
        "rounds=1",
        "--set",
        "local_epochs=1",
        "--set",
        "transitions_per_client=300",
        "--set",
        "client_mix={expert: 1, random: 1}",
        "--set",
        "hidden_sizes=16,16",
        "--set",
        "batch_size=64",
        "--set",
        "eval_episodes=1",
        "--set",
        "final_eval_episodes=1",
        "--set",
        "engine=batched",  # the built-in task's data from the package; its Flower apps: the walkthrough's run
    )
    assert process.returncode == 0, process.stdout[-3000:] + process.stderr[-3000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rounds"] == 1 and summary["task"] == "pendulum"
    assert (run_dir / "policy.npz").is_file() and (run_dir / "metrics.csv").is_file()


def test_installed_package_finds_the_committed_behaviour_policies(installed, tmp_path):
    process = run(installed, tmp_path, "behaviours", "hopper", "--episodes", "1")
    assert process.returncode == 0, process.stderr[-3000:]
    assert "hopper         expert" in process.stdout and "hopper         medium" in process.stdout


def walkthrough_blocks() -> dict[str, list[tuple[str, str]]]:
    """docs/own-data.md's fenced blocks, (language, text), by the heading of their section."""
    sections: dict[str, list[tuple[str, str]]] = {}
    heading = ""
    for part in re.split(r"^(## .*)$", (REPO / "docs" / "own-data.md").read_text(), flags=re.M):
        if part.startswith("## "):
            heading = part[3:].strip()
        else:
            sections[heading] = re.findall(r"^```(\w+)\n(.*?)^```", part, flags=re.S | re.M)
    return sections


def test_the_own_data_walkthrough_runs_as_written(installed, tmp_path):
    """docs/own-data.md from the installed package in an empty directory: its data script, its config, its
    `--processes` federation and its numpy policy in the environment, each as the page shows it."""
    blocks = walkthrough_blocks()
    [(_, make_data)] = blocks["2. Write the datasets"]
    [(_, config)] = blocks["3. The config"]
    [(_, commands)] = blocks["4. A federation with `--processes`"]
    [(_, act)] = blocks["6. The exported policy, with numpy alone"]
    (tmp_path / "make_data.py").write_text(make_data)
    (tmp_path / "own.yaml").write_text(config)
    (tmp_path / "act.py").write_text(act)
    python = str(installed / "bin" / "python")
    listed = run(installed, tmp_path, "tasks")
    assert listed.returncode == 0 and "offline" in listed.stdout, listed.stderr[-2000:]
    made = subprocess.run([python, "make_data.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr[-3000:]
    federation = commands.splitlines()[0].split("#")[0].split()  # fedora run own.yaml --processes
    assert federation[0] == "fedora" and "--processes" in federation
    process = run(installed, tmp_path, *federation[1:], timeout=900)
    assert process.returncode == 0, process.stdout[-3000:] + process.stderr[-3000:]
    assert "final federated policy over 2 episodes" in process.stdout
    acted = subprocess.run([python, "act.py"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert acted.returncode == 0, acted.stderr[-3000:]
    assert re.fullmatch(r"return \d+", acted.stdout.strip()), acted.stdout
