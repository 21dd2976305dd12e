"""fedora_tools.gpu_check, run at tiny sizes on the CPU: the one GPU session that comes should not spend its
budget on a broken script."""

import json
from pathlib import Path

import pytest
import torch

from fedora_tools.gpu_check import PRECISIONS, main, run_checks, table


def test_every_check_runs_and_is_logged_as_it_finishes(tmp_path: Path) -> None:
    rows = run_checks(tmp_path, "cpu", steps=2, bench_clients=(2,), round_clients=2, round_steps=3, dataset_size=300)
    logged = [json.loads(line) for line in (tmp_path / "gpu-check.jsonl").read_text().splitlines()]
    assert logged == json.loads(json.dumps(rows))
    header, equivalence, *timed = rows
    assert header["device"] == "cpu" and header["torch"] == torch.__version__
    # Without CUDA the equivalence tests skip, and a check where nothing ran is not a pass.
    assert equivalence["passed"] is torch.cuda.is_available()
    assert [(row["check"], row["clients"], row["precision"]) for row in timed] == [
        ("bench, 2 clients", 2, precision) for precision in PRECISIONS
    ] + [("Hopper round: 2 of 50 clients x 3 steps", 2, precision) for precision in PRECISIONS]
    assert all(float(row["client_steps_per_s"]) > 0 and row["device"] == "cpu" for row in timed)
    assert len(table(rows).splitlines()) == 2 + len(rows) - 1  # header, rule, a line per check


@pytest.mark.skipif(torch.cuda.is_available(), reason="the refusal is for a machine without CUDA")
def test_without_cuda_the_check_refuses_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == "no CUDA device: the GPU check needs one"
    assert not (tmp_path / "gpu-check.jsonl").exists()
