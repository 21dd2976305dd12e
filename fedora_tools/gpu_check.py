"""The GPU check: one command for a machine with one CUDA GPU, sized to finish well within 15 minutes.

    python -m fedora_tools.gpu_check --out DIR

1. The CUDA equivalence test: ``tests/test_batched.py -k cuda`` (the batched learner on the GPU ends each round
   as the single learners on the CPU do, every algorithm, fp32, within the test's tolerance).
2. ``fedora bench``'s batched measurement at 10, 50 and 200 Hopper-sized clients, fp32 and bf16.
3. The paper's Hopper round (Fig. 2's setting: 50 clients, 20 per round): 20 clients of |D_i| = 5000, each
   K = 20 epochs x floor(5000 / 256) = 380 local steps, as one batched computation, fp32 and bf16.

It needs torch (with CUDA), numpy, pyyaml, dp-accounting and pytest with hypothesis, and none of Flower, gymnasium or
MuJoCo: the bench and the round train on synthetic data of Hopper's shapes, which costs what Hopper's data costs.
Each result is one JSON line in DIR/gpu-check.jsonl (the device and torch version on the first), and a markdown
table of them is printed at the end for docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

from common.algorithm.learner import local_steps_per_round
from common.runs.benchmark import benchmark_local_update

REPO = Path(__file__).resolve().parents[1]
BENCH_CLIENTS = (10, 50, 200)
PRECISIONS = ("fp32", "bf16")
HOPPER_ROUND_CLIENTS = 20  # of 50, per round
HOPPER_DATASET_SIZE = 5000
HOPPER_LOCAL_STEPS = local_steps_per_round(20, 256, HOPPER_DATASET_SIZE)


def equivalence_test() -> dict[str, object]:
    started = time.perf_counter()
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_batched.py", "-k", "cuda"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    summary = (result.stdout.strip().splitlines() or [""])[-1]
    return {
        "check": "cuda equivalence (tests/test_batched.py -k cuda)",
        "passed": result.returncode == 0 and " passed" in summary,  # all skipped (no CUDA seen) is no pass
        "summary": summary,
        "seconds": round(time.perf_counter() - started, 1),
    }


def bench(
    clients: int, precision: str, steps: int, device: str, dataset_size: int = HOPPER_DATASET_SIZE
) -> dict[str, object]:
    result = benchmark_local_update(
        steps=steps,
        clients=clients,
        engine="batched",
        precision=precision,
        dataset_size=dataset_size,
        device=device,
        warmup=min(200, steps),
    )
    return {"check": f"bench, {clients} clients", **result}


def table(rows: list[dict[str, object]]) -> str:
    lines = ["| check | precision | client steps/s | steps | seconds |", "| --- | --- | --- | --- | --- |"]
    for row in rows:
        if "client_steps_per_s" in row:
            lines.append(
                f"| {row['check']} | {row['precision']} | {float(row['client_steps_per_s']):.0f} | "
                f"{row['steps']} | {float(row['seconds']):.1f} |"
            )
        elif "passed" in row:
            lines.append(f"| {row['check']} | | {'passed' if row['passed'] else 'FAILED'}: {row['summary']} | | |")
    return "\n".join(lines)


def run_checks(
    out: Path,
    device: str,
    steps: int,
    bench_clients: tuple[int, ...] = BENCH_CLIENTS,
    round_clients: int = HOPPER_ROUND_CLIENTS,
    round_steps: int = HOPPER_LOCAL_STEPS,
    dataset_size: int = HOPPER_DATASET_SIZE,
) -> list[dict[str, object]]:
    """Every check in order, each row appended to OUT/gpu-check.jsonl as it finishes (a run cut short keeps
    what it measured). The sizes are the check's; a test passes smaller ones."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, object]] = []
    with (out / "gpu-check.jsonl").open("w") as log:

        def record(row: dict[str, object]) -> None:
            rows.append(row)
            log.write(json.dumps(row) + "\n")
            log.flush()
            print(json.dumps(row), flush=True)

        name = torch.cuda.get_device_name(0) if device.startswith("cuda") else device
        record({"device": name, "torch": torch.__version__, "cuda": torch.version.cuda})
        record(equivalence_test())
        for clients in bench_clients:
            for precision in PRECISIONS:
                record(bench(clients, precision, steps, device, dataset_size))
        for precision in PRECISIONS:
            row = bench(round_clients, precision, round_steps, device, dataset_size)
            record({**row, "check": f"Hopper round: {round_clients} of 50 clients x {round_steps} steps"})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="directory for gpu-check.jsonl")
    parser.add_argument("--steps", type=int, default=1000, help="timed steps of each bench")
    parser.add_argument("--device", default="cuda", help="cuda (the check); cpu only to try the script itself")
    args = parser.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("no CUDA device: the GPU check needs one", file=sys.stderr)
        return 2
    rows = run_checks(args.out, args.device, args.steps)
    print(table(rows))
    return 0 if all(row.get("passed", True) for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
