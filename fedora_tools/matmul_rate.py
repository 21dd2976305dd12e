"""This host's matmul rates, the ceiling a local step's arithmetic runs against: one 2048² matmul, a
[n, 256, 256] batched matmul (a hidden layer of n stacked members), and each layer of the batched learner's
Hopper-sized twin critic (10 clients' heads as 20 members, a batch of 256, 14 -> 256 -> 256 -> 1), in fp32
and bf16.

    python -m fedora_tools.matmul_rate [--threads 2] [--passes 3]

One JSON line a pass, GFLOP/s by shape and precision. The critic's layers are timed as ``StackedMLP`` runs
them (``baddbmm`` with the bias broadcast), on operands already in the precision (no autocast cast)."""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import torch

from common.algorithm.batched import StackedMLP

Product = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
HOPPER_CRITIC = {"input": (14, 256), "hidden": (256, 256), "head": (256, 1)}  # (in, out) of each layer


def product_flop(left: tuple[int, ...], right: tuple[int, ...]) -> int:
    """2 · members · rows · inner · columns for a (batched) matmul of a ``left`` by a ``right`` operand."""
    *members, rows, inner = left
    return 2 * math.prod(members) * rows * inner * right[-1]


def rate(product: Product, left: tuple[int, ...], right: tuple[int, ...], dtype: torch.dtype, repeats: int) -> float:
    """GFLOP/s of ``product`` of random operands over ``repeats`` calls, after two untimed ones."""
    a, b = torch.randn(left, dtype=dtype), torch.randn(right, dtype=dtype)
    product(a, b)
    product(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        product(a, b)
    return product_flop(left, right) * repeats / (time.perf_counter() - start) / 1e9


def layer(members: int, out: int, dtype: torch.dtype) -> Product:
    """One stacked layer, with a [members, 1, out] bias, through the batched learner's own ``StackedMLP``."""
    bias = torch.randn(members, 1, out, dtype=dtype)
    return lambda x, weight: StackedMLP([weight], [bias]).forward(x)


def rates(
    members: tuple[int, ...] = (10, 30), critic_members: int = 20, batch: int = 256, square: int = 2048
) -> dict[str, float]:
    measured = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        measured[f"mm {square}x{square} {name}"] = round(rate(torch.mm, (square,) * 2, (square,) * 2, dtype, 20), 1)
        for n in members:
            shape = (n, 256, 256)
            measured[f"bmm [{n},256,256] {name}"] = round(rate(torch.bmm, shape, shape, dtype, 200), 1)
        for layer_name, (fan_in, fan_out) in HOPPER_CRITIC.items():
            left, right = (critic_members, batch, fan_in), (critic_members, fan_in, fan_out)
            gflop_per_s = rate(layer(critic_members, fan_out, dtype), left, right, dtype, 200)
            measured[f"critic {layer_name} {fan_in}->{fan_out} {name}"] = round(gflop_per_s, 1)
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
