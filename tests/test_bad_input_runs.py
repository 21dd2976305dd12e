"""Bad input, third pass (issue 31): run directories that collide, settings that cannot run, damaged run files,
results that were wrong or unflagged, huge grids, and failed starts that left run directories behind.

Every case runs ``fedora``'s entry point, ``fedora_server.cli.main``, on tiny Pendulum runs (batched engine, one
thread), in this process with its output captured (a fresh interpreter's start-up, 10-25 s here, was most of each
case's time), and the first one also as a user starts it, in a subprocess. A refusal is one line on stderr and
exit status 2, never a traceback.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

TINY = {
    "rounds": 1,
    "local_epochs": 1,
    "eval_every": 1,
    "eval_episodes": 1,
    "final_eval_episodes": 1,
    "transitions_per_client": 300,
    "hidden_sizes": [16, 16],
    "batch_size": 64,
    "client_mix": {"expert": 1, "random": 1},
    "engine": "batched",
    "parallel_clients": 1,  # one thread: the batched engine's two would wait on each other beside the other worker
}
TINY_SETS = [item for key, value in TINY.items() for item in ("--set", f"{key}={json.dumps(value)}")]


def fedora(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    """``fedora ARGS`` in this process, under ``env``, its exit status and output captured."""
    from fedora_server.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    saved = dict(os.environ)
    os.environ.update(env)
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            status = main(list(args))
    finally:
        os.environ.clear()
        os.environ.update(saved)
    return subprocess.CompletedProcess(["fedora", *args], status, stdout.getvalue(), stderr.getvalue())


def fedora_process(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    """``fedora ARGS`` as a user starts it: the console entry point in a fresh interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "fedora_server.cli", *args], env=env, capture_output=True, text=True, timeout=300
    )


def assert_one_line(process: subprocess.CompletedProcess, *words: str) -> str:
    """Exit status 2 and a single ``fedora: ...`` line on stderr that names ``words``."""
    lines = process.stderr.strip().splitlines()
    assert process.returncode == 2, process.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith("fedora: "), process.stderr[-3000:]
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def experiment_file(
    path: Path, grid: dict | None = None, cells: list | None = None, settings: dict | None = None, name: str = "e"
) -> Path:
    body = {"name": name, "base": "pendulum", "set": {**TINY, **(settings or {})}, "grid": grid or {"seed": [0]}}
    if cells:
        body["cells"] = cells
    path.write_text(yaml.safe_dump(body))
    return path


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> dict[str, str]:
    """The datasets cache every test of the module shares (built by the first run)."""
    return {**os.environ, "FEDORA_DATA_DIR": str(tmp_path_factory.mktemp("data")), "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def finished(tmp_path_factory, env) -> Path:
    """A finished tiny experiment of one cell over seeds 0 and 1 (its output directory)."""
    root = tmp_path_factory.mktemp("finished")
    out = root / "out"
    process = fedora("experiment", str(experiment_file(root / "e.yaml", {"seed": [0, 1]})), "--out", str(out), env=env)
    assert process.returncode == 0, process.stderr[-3000:]
    return out


def copied_run(finished: Path, tmp_path: Path, unfinished: bool = True) -> Path:
    """A copy of seed 0's run directory; ``unfinished``: without its summary, so --resume has work to do."""
    (run_dir,) = [p for p in (finished / "runs").iterdir() if p.name.endswith("seed0")]
    copy = Path(shutil.copytree(run_dir, tmp_path / run_dir.name))
    if unfinished:
        (copy / "summary.json").unlink()
    return copy


# --- 1. two cells, one run directory; repeated grid values; duplicated runs in a report ---


def test_cells_whose_names_map_to_one_run_directory_are_refused(tmp_path, env):
    cells = [{"name": "a b", "set": {"local_epochs": 1}}, {"name": "a_b", "set": {"local_epochs": 2}}]
    process = fedora_process(
        "experiment",
        str(experiment_file(tmp_path / "e.yaml", cells=cells)),
        "--out",
        str(tmp_path / "out"),
        "--list",
        env=env,
    )
    assert_one_line(process, "'a b'", "'a_b'", "a_b__seed0")


@pytest.mark.parametrize("grid", [{"seed": [0, 0]}, {"algorithm": ["fedora", "fedora"], "seed": [0]}])
def test_repeated_grid_values_are_refused(tmp_path, env, grid):
    process = fedora(
        "experiment", str(experiment_file(tmp_path / "e.yaml", grid)), "--out", str(tmp_path / "out"), "--list", env=env
    )
    field = next(field for field, values in grid.items() if len(values) == 2)
    assert_one_line(process, f"grid field '{field}'", "repeat")


def test_repeated_seeds_on_the_command_line_are_refused(tmp_path, env):
    process = fedora(
        "experiment",
        str(experiment_file(tmp_path / "e.yaml")),
        "--seeds",
        "1,1",
        "--out",
        str(tmp_path / "out"),
        "--list",
        env=env,
    )
    assert_one_line(process, "--seeds", "repeat")


def test_report_counts_each_cell_and_seed_once(finished, tmp_path, env):
    copy = shutil.copytree(finished, tmp_path / "copy")
    process = fedora("report", str(finished), str(copy), "--out", str(tmp_path / "report"), env=env)
    assert process.returncode == 0, process.stderr[-3000:]
    (cell,) = json.loads((tmp_path / "report" / "results.json").read_text())["cells"]
    assert cell["seeds"] == [0, 1]
    assert len(cell["run_dirs"]) == 2
    assert "seed 0" in process.stderr and "counted once" in process.stderr
    assert "| default | 2 |" in process.stdout


# --- 4. settings that validate but cannot run ---


@pytest.mark.parametrize(
    "setting, field",
    [
        ("client_mix={expert: 2147483647}", "client_mix"),
        ("batch_size=2147483647", "batch_size"),
        ("transitions_per_client=2147483647", "transitions_per_client"),
    ],
)
def test_settings_beyond_memory_are_refused_before_a_run_directory(tmp_path, env, setting, field):
    out = tmp_path / "runs"
    process = fedora("run", "pendulum", *TINY_SETS, "--set", setting, "--set", f"output_dir={out}", env=env)
    assert_one_line(process, field, "memory")
    assert not out.exists()


# --- 6. one line where a traceback was ---


@pytest.mark.parametrize("seeds", [["a", "b"], [2.7]])
def test_grid_seeds_must_be_whole_numbers(tmp_path, env, seeds):
    process = fedora(
        "experiment",
        str(experiment_file(tmp_path / "e.yaml", {"seed": seeds})),
        "--out",
        str(tmp_path / "out"),
        "--list",
        env=env,
    )
    assert_one_line(process, "seed", repr(seeds[0]))


@pytest.mark.parametrize("damage", ["truncated", "empty", "random"])
def test_resume_with_a_damaged_checkpoint_is_one_line(finished, tmp_path, env, damage):
    run_dir = copied_run(finished, tmp_path)
    checkpoint = run_dir / "checkpoints" / "latest.pt"
    content = checkpoint.read_bytes()
    checkpoint.write_bytes(
        {"truncated": content[: len(content) // 2], "empty": b"", "random": os.urandom(len(content))}[damage]
    )
    assert_one_line(fedora("run", "--resume", str(run_dir), env=env), "latest.pt")


def test_resume_with_a_corrupt_summary_is_one_line(finished, tmp_path, env):
    run_dir = copied_run(finished, tmp_path, unfinished=False)
    (run_dir / "summary.json").write_text('{"status": "fini')
    assert_one_line(fedora("run", "--resume", str(run_dir), env=env), "summary.json")


def test_resume_with_a_metrics_row_short_of_columns_is_one_line(finished, tmp_path, env):
    run_dir = copied_run(finished, tmp_path)
    metrics = run_dir / "metrics.csv"
    header, row = metrics.read_text().splitlines()[:2]
    metrics.write_text(f"{header}\n{','.join(row.split(',')[:3])}\n")
    assert_one_line(fedora("run", "--resume", str(run_dir), env=env), "metrics.csv")


@pytest.mark.parametrize("damage", ["truncated summary", "list summary", "broken config"])
def test_report_over_damaged_run_files_is_one_line(finished, tmp_path, env, damage):
    copy = Path(shutil.copytree(finished, tmp_path / "copy"))
    run_dir = min((copy / "runs").iterdir())
    name = "config.yaml" if damage == "broken config" else "summary.json"
    text = (run_dir / name).read_text()
    (run_dir / name).write_text(
        {
            "truncated summary": text[: len(text) // 2],
            "list summary": "[1, 2]",
            "broken config": "seed: [0\nalgorithm: {",
        }[damage]
    )
    assert_one_line(fedora("report", str(copy), env=env), name)


# --- 7. results wrong or unflagged ---


@pytest.mark.parametrize("content", ["", "round,server_return\n1,"])
def test_a_run_without_evaluated_rounds_is_flagged_and_written_as_null(finished, tmp_path, env, content):
    copy = Path(shutil.copytree(finished, tmp_path / "copy"))
    run_dir = min((copy / "runs").iterdir())
    (run_dir / "metrics.csv").write_text(content)
    process = fedora("report", str(copy), env=env)
    assert process.returncode == 0, process.stderr[-3000:]
    assert "nan" not in process.stdout.lower()
    assert str(run_dir) in process.stderr and "warning" in process.stderr

    def refuse(constant: str):
        raise AssertionError(f"results.json holds a bare {constant}")

    (cell,) = json.loads((copy / "results.json").read_text(), parse_constant=refuse)["cells"]
    assert cell["best_normalized_score"]["per_seed"]["0"] is None


def test_resume_after_metrics_were_deleted_is_one_line(finished, tmp_path, env):
    run_dir = copied_run(finished, tmp_path)
    (run_dir / "metrics.csv").unlink()
    assert_one_line(fedora("run", "--resume", str(run_dir), env=env), "metrics.csv", "round 1")
    assert not (run_dir / "summary.json").exists()


def test_resume_refuses_a_hand_edited_config_naming_the_fields(finished, tmp_path, env):
    run_dir = copied_run(finished, tmp_path)
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    config.update(algorithm="fed-a", actor_lr=0.1)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    line = assert_one_line(fedora("run", "--resume", str(run_dir), env=env), "algorithm", "actor_lr")
    assert "weighting" not in line  # the preset's switches follow from the algorithm: not named apart
    assert not (run_dir / "summary.json").exists()


def test_a_huge_field_in_metrics_does_not_crash_resume_or_report(finished, tmp_path, env):
    copy = Path(shutil.copytree(finished, tmp_path / "copy"))
    run_dir = min((copy / "runs").iterdir())
    metrics = run_dir / "metrics.csv"
    header, *rows = metrics.read_text().splitlines()
    huge = "c" * 5_000_000
    metrics.write_text("\n".join([f"{header},policy_value/{huge}", *[f"{row},1.0" for row in rows]]) + "\n")
    report = fedora("report", str(copy), env=env)
    assert report.returncode == 0, report.stderr[-3000:]
    (run_dir / "summary.json").unlink()
    resumed = fedora("run", "--resume", str(run_dir), env=env)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "Traceback" not in report.stderr + resumed.stderr


# --- 8. huge grids ---


def big_grid(path: Path, seeds: int, epochs: int, settings: dict | None = None) -> Path:
    return experiment_file(
        path, {"seed": list(range(seeds)), "local_epochs": list(range(1, epochs + 1))}, settings=settings
    )


def test_a_grid_over_the_threshold_asks_for_yes(tmp_path, env):
    # every run would fail at once on the missing partition: what this test times is the refusal before it
    file = big_grid(tmp_path / "e.yaml", 30, 50, {"partition_dir": str(tmp_path / "none")})
    started = time.monotonic()
    process = fedora("experiment", str(file), "--out", str(tmp_path / "out"), env=env)
    assert_one_line(process, "1500 runs", "--yes")
    assert time.monotonic() - started < 120  # the refusal comes before planning: what remains is start-up
    assert not (tmp_path / "out").exists()


def test_planning_is_linear_in_the_grid(tmp_path, env):
    file = big_grid(tmp_path / "e.yaml", 100, 100)
    started = time.monotonic()
    process = fedora("experiment", str(file), "--out", str(tmp_path / "out"), "--list", "--yes", env=env)
    assert process.returncode == 0, process.stderr[-3000:]
    assert len(process.stdout.splitlines()) == 10_000
    assert time.monotonic() - started < 120  # was 4 min 44 s; about 30 s here beside other runs


# --- 9. failed starts remove what they made ---


@pytest.mark.parametrize(
    "setting, field",
    [
        ("partition_dir=/etc", "partition_dir"),
        ("data_dir=/proc", "data_dir"),
        ("client_mix={expert: 2147483647}", "client_mix"),
    ],
)
def test_failed_starts_leave_no_run_directory(tmp_path, env, setting, field):
    out = tmp_path / "runs"
    out.mkdir()
    (out / "kept.txt").write_text("someone else's")
    process = fedora("run", "pendulum", *TINY_SETS, "--set", setting, "--set", f"output_dir={out}", env=env)
    assert_one_line(process, field)
    assert sorted(p.name for p in out.iterdir()) == ["kept.txt"]


def test_a_failed_start_in_an_experiment_leaves_no_run_directory(tmp_path, env):
    file = experiment_file(tmp_path / "e.yaml", settings={"partition_dir": "/etc"})
    process = fedora("experiment", str(file), "--out", str(tmp_path / "out"), env=env)
    assert_one_line(process, "partition_dir")
    assert not list((tmp_path / "out").rglob("config.yaml"))
