"""torch.compile against eager for the batched learner's heaviest piece: the stacked twin critic's forward and
backward (Hopper sizes: 10 clients' twin heads as 20 members, a batch of 256, 14 inputs -> 256 -> 256 -> 1).

    python -m fedora_tools.compile_trial [--members 20] [--steps 200] [--passes 3] [--threads 2]

Passes alternate eager and compiled in fp32 and bf16 (autocast) after each variant's warm-up, and each
measurement is one JSON line: milliseconds a step and the rate in GFLOP/s."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import torch

from common.algorithm.batched import StackedMLP

Forward = Callable[[torch.Tensor, list[torch.Tensor], list[torch.Tensor]], torch.Tensor]


def stacked_mlp(x: torch.Tensor, weights: list[torch.Tensor], biases: list[torch.Tensor]) -> torch.Tensor:
    """The batched learner's own ``StackedMLP.forward``, as a function of the tensors for torch.compile."""
    return StackedMLP(weights, biases).forward(x)


def critic(members: int, widths: list[int], seed: int = 0) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    generator = torch.Generator().manual_seed(seed)
    weights = [
        (torch.randn(members, fan_in, fan_out, generator=generator) / fan_in**0.5).requires_grad_()
        for fan_in, fan_out in zip(widths, widths[1:])
    ]
    biases = [torch.zeros(members, 1, fan_out).requires_grad_() for fan_out in widths[1:]]
    return weights, biases


def step(
    forward: Forward, x: torch.Tensor, weights: list[torch.Tensor], biases: list[torch.Tensor], bf16: bool
) -> None:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        y = forward(x, weights, biases)
    y.float().square().mean().backward()
    for tensor in weights + biases:
        tensor.grad = None


def step_flop(members: int, batch: int, widths: list[int]) -> int:
    """Forward 2·M·B·Σ in·out; backward twice that, less the first layer's input gradient."""
    layers = list(zip(widths, widths[1:]))
    forward = sum(2 * members * batch * fan_in * fan_out for fan_in, fan_out in layers)
    first_input_gradient = 2 * members * batch * layers[0][0] * layers[0][1]
    return 3 * forward - first_input_gradient


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=20)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--hidden", type=int, default=256)
    parser.add_argument("--inputs", type=int, default=14)
    parser.add_argument("--steps", type=int, default=200, help="timed steps a measurement")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps first (the compiled one compiles)")
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    widths = [args.inputs, args.hidden, args.hidden, 1]
    x = torch.randn(args.members, args.batch, args.inputs, generator=torch.Generator().manual_seed(1))
    flop = step_flop(args.members, args.batch, widths)
    variants: dict[str, Forward] = {"eager": stacked_mlp, "compiled": torch.compile(stacked_mlp)}
    for precision, bf16 in (("fp32", False), ("bf16", True)):
        weights, biases = critic(args.members, widths)
        for name, forward in variants.items():
            start = time.perf_counter()
            for _ in range(args.warmup):
                step(forward, x, weights, biases, bf16)
            warmup = round(time.perf_counter() - start, 2)
            print(json.dumps({"variant": name, "precision": precision, "warmup_s": warmup}))
        for pass_ in range(1, args.passes + 1):
            for name, forward in variants.items():
                start = time.perf_counter()
                for _ in range(args.steps):
                    step(forward, x, weights, biases, bf16)
                seconds = (time.perf_counter() - start) / args.steps
                row = {"variant": name, "precision": precision, "pass": pass_, "ms_a_step": round(seconds * 1e3, 3)}
                print(json.dumps(row | {"gflop_per_s": round(flop / seconds / 1e9, 1)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
