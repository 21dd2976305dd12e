"""fedora_tools.compile_trial: its GFLOP/s rests on step_flop, checked against torch's own FLOP counter."""

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from fedora_tools.compile_trial import critic, stacked_mlp, step, step_flop


@pytest.mark.parametrize("members, batch, widths", [(20, 256, [14, 256, 256, 1]), (3, 7, [5, 11, 4])])
def test_step_flop_counts_what_a_step_runs(members: int, batch: int, widths: list[int]) -> None:
    weights, biases = critic(members, widths)
    x = torch.randn(members, batch, widths[0])
    with FlopCounterMode(display=False) as counter:
        step(stacked_mlp, x, weights, biases, bf16=False)
    assert counter.get_total_flops() == step_flop(members, batch, widths)
