"""This host's matmul rates, the ceiling a local step's arithmetic runs against: one 2048² matmul and a
[n, 256, 256] batched matmul (a hidden layer of n stacked members), in fp32 and bf16.

    python -m fedora_tools.matmul_rate [--threads 2] [--passes 3]

One JSON line a pass, GFLOP/s by shape and precision."""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import torch


def rate(
    product: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    shape: tuple[int, ...],
    dtype: torch.dtype,
    repeats: int,
) -> float:
    """GFLOP/s of ``product`` of two random ``shape`` operands over ``repeats`` calls, after two untimed ones."""
    a, b = torch.randn(shape, dtype=dtype), torch.randn(shape, dtype=dtype)
    *members, rows, inner = shape
    flop = 2 * math.prod(members) * rows * inner * shape[-1]
    product(a, b)
    product(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        product(a, b)
    return flop * repeats / (time.perf_counter() - start) / 1e9


def rates(members: tuple[int, ...] = (10, 30)) -> dict[str, float]:
    measured = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        measured[f"mm 2048x2048 {name}"] = round(rate(torch.mm, (2048, 2048), dtype, 20), 1)
        for n in members:
            measured[f"bmm [{n},256,256] {name}"] = round(rate(torch.bmm, (n, 256, 256), dtype, 200), 1)
    return measured


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--passes", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    for pass_ in range(1, args.passes + 1):
        print(json.dumps({"pass": pass_, "threads": args.threads} | rates()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
