"""FusedAdam is torch.optim.Adam(fused=True), bit for bit and state for state, without importing torch._dynamo."""

from __future__ import annotations

import subprocess
import sys

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.adam import FusedAdam


def two_models(seed: int) -> tuple[torch.nn.Module, torch.nn.Module]:
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 3))
    twin = torch.nn.Sequential(torch.nn.Linear(5, 7), torch.nn.ReLU(), torch.nn.Linear(7, 3))
    twin.load_state_dict(model.state_dict())
    return model, twin


def step(model: torch.nn.Module, optimizer, x: torch.Tensor) -> None:
    optimizer.zero_grad()
    model(x).pow(2).mean().backward()
    optimizer.step()


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 12), lr=st.floats(1e-5, 1e-1))
def test_fused_adam_updates_bitwise_as_torchs_fused_adam(seed, steps, lr):
    model, twin = two_models(seed)
    theirs = torch.optim.Adam(model.parameters(), lr=lr, fused=True)
    ours = FusedAdam(list(twin.parameters()), lr)
    generator = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(16, 5, generator=generator)
        step(model, theirs, x)
        step(twin, ours, x)
    for a, b in zip(model.parameters(), twin.parameters()):
        assert torch.equal(a, b)


def test_state_dicts_move_both_ways_between_torchs_adam_and_fused_adam():
    model, twin = two_models(0)
    theirs = torch.optim.Adam(model.parameters(), lr=3e-4, fused=True)
    ours = FusedAdam(list(twin.parameters()), 3e-4)
    x = torch.randn(16, 5)
    assert ours.state_dict()["state"] == {} and theirs.state_dict()["state"] == {}
    for _ in range(3):
        step(model, theirs, x)
        step(twin, ours, x)
    saved = ours.state_dict()
    assert saved["param_groups"][0].keys() == theirs.state_dict()["param_groups"][0].keys()
    for index, entry in theirs.state_dict()["state"].items():
        for key, value in entry.items():
            assert torch.equal(saved["state"][index][key], value), (index, key)
    # torch's state continues in FusedAdam, and FusedAdam's in torch's, with the same next update
    moved_model, moved_twin = two_models(1)
    moved_model.load_state_dict(model.state_dict())
    moved_twin.load_state_dict(model.state_dict())
    resumed_ours = FusedAdam(list(moved_twin.parameters()), 3e-4)
    resumed_ours.load_state_dict(theirs.state_dict())
    resumed_theirs = torch.optim.Adam(moved_model.parameters(), lr=3e-4, fused=True)
    resumed_theirs.load_state_dict(saved)
    for optimizer, net in ((theirs, model), (resumed_ours, moved_twin), (resumed_theirs, moved_model)):
        step(net, optimizer, x)
    for a, b, c in zip(model.parameters(), moved_twin.parameters(), moved_model.parameters()):
        assert torch.equal(a, b) and torch.equal(a, c)


def test_a_state_for_another_model_is_refused_in_one_line():
    model, twin = two_models(0)
    ours = FusedAdam(list(twin.parameters()), 1e-3)
    step(twin, ours, torch.randn(4, 5))
    other = FusedAdam(list(torch.nn.Linear(5, 7).parameters()), 1e-3)
    try:
        other.load_state_dict(ours.state_dict())
    except ValueError as error:
        assert "Adam state" in str(error) and "\n" not in str(error)
    else:
        raise AssertionError("a state for four parameters loaded into a model with two")


def test_a_client_round_does_not_import_torch_dynamo():
    """What every flwr-clientapp process pays: building and running a LocalLearner must not import dynamo."""
    code = """
import sys
import numpy as np, torch
from common.algorithm.learner import LocalLearner, LocalObjective, ModelSpec, initial_vectors
from common.data.transitions import TransitionDataset
rng = np.random.default_rng(0)
n = 300
data = TransitionDataset(rng.normal(size=(n, 3)).astype(np.float32), rng.uniform(-1, 1, (n, 2)).astype(np.float32),
                         rng.normal(size=n).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32),
                         np.zeros(n, dtype=np.float32), np.zeros(n, dtype=np.float32))
spec = ModelSpec(3, 2, 1.0, (16, 16))
learner = LocalLearner(spec, LocalObjective(True, 1.0, 1.0, True, 0.995, 0, 2.5, 0.99, 0.005, 0.2, 0.5, 2, 32), data,
                       3e-4, 3e-4, torch.device("cpu"), 0)
actor, critic = initial_vectors(spec, 0)
learner.run_round(actor, critic, 4)
learner.load_state_bytes(learner.state_bytes())
print("torch._dynamo" in sys.modules)
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "False"
