"""fedora_tools.matmul_rate: its GFLOP/s rest on product_flop, checked against torch's own FLOP counter."""

import math

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from fedora_tools.matmul_rate import HOPPER_CRITIC, layer, product_flop, rates


@pytest.mark.parametrize("fan_in, fan_out", HOPPER_CRITIC.values())
def test_product_flop_counts_what_a_critic_layer_runs(fan_in: int, fan_out: int) -> None:
    left, right = (20, 256, fan_in), (20, fan_in, fan_out)
    with FlopCounterMode(display=False) as counter:
        layer(20, fan_out, torch.float32)(torch.randn(left), torch.randn(right))
    assert counter.get_total_flops() == product_flop(left, right)


def test_product_flop_of_a_plain_matmul() -> None:
    with FlopCounterMode(display=False) as counter:
        torch.mm(torch.randn(3, 5), torch.randn(5, 7))
    assert counter.get_total_flops() == product_flop((3, 5), (5, 7)) == 2 * 3 * 5 * 7


def test_a_pass_names_every_shape_in_both_precisions() -> None:
    measured = rates(members=(2,), critic_members=2, batch=8, square=16)  # small: bf16 may run emulated here
    shapes = ["mm 16x16", "bmm [2,256,256]", "critic input 14->256", "critic hidden 256->256", "critic head 256->1"]
    assert sorted(measured) == sorted(f"{shape} {precision}" for shape in shapes for precision in ("fp32", "bf16"))
    assert all(math.isfinite(value) for value in measured.values())
