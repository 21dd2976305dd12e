"""The local update's terms (common/algorithm/losses.py) over a leading client axis are each client's own."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from common.algorithm.losses import (
    LocalObjective,
    actor_loss,
    critic_loss,
    critic_target,
    decayed,
    policy_value,
)
from common.algorithm.networks import ActionScale
from common.runs.config import ExperimentConfig, objective, resolve

FEDORA = objective(resolve(ExperimentConfig(algorithm="fedora")))
SHAPES = st.tuples(st.integers(1, 4), st.integers(1, 9), st.integers(1, 3))  # clients, batch, action dims


def random(*shape: int, seed: int) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


@settings(max_examples=60, deadline=None)
@given(SHAPES, st.booleans(), st.integers(0, 2**16))
def test_critic_target_over_clients_is_each_clients_target(shape, optimistic, seed):
    clients, batch, actions = shape
    goal = dataclasses.replace(FEDORA, optimistic_critic=optimistic)
    r, done = random(clients, batch, seed=seed), (random(clients, batch, seed=seed + 1) > 0.5).float()
    s2, noise = random(clients, batch, 3, seed=seed + 2), random(clients, batch, actions, seed=seed + 3)
    weights = random(clients, 3, actions, seed=seed + 4)
    heads = random(clients, 2, 3 + actions, seed=seed + 5)

    def policy(c):  # a linear-tanh policy per client; c None: all clients at once
        return lambda s: torch.tanh(s @ (weights if c is None else weights[c]))

    def twins(c, shift):  # two linear heads per client: [..., 2, B]
        def q(s, a):
            x = torch.cat([s, a], -1)
            return (x @ (heads if c is None else heads[c]).transpose(-1, -2)).transpose(-1, -2) + shift

        return q

    bounds = ActionScale(1.0) if actions == 1 else ActionScale(1.0, (-1.0,) + (0.0,) * (actions - 1), (1.0,) * actions)
    together = critic_target(goal, bounds, r, s2, done, noise, policy(None), twins(None, 0.0), twins(None, 0.3))
    for c in range(clients):
        alone = critic_target(goal, bounds, r[c], s2[c], done[c], noise[c], policy(c), twins(c, 0.0), twins(c, 0.3))
        torch.testing.assert_close(together[c], alone)
    plain = critic_target(
        dataclasses.replace(goal, optimistic_critic=False),
        bounds,
        r,
        s2,
        done,
        noise,
        policy(None),
        twins(None, 0.0),
        twins(None, 0.3),
    )
    assert bool(torch.all(together >= plain - 1e-6))  # optimism never lowers the target


@settings(max_examples=60, deadline=None)
@given(SHAPES, st.floats(0.0, 2.0), st.floats(0.0, 2.0), st.integers(0, 2**16))
def test_actor_and_critic_losses_over_clients_are_each_clients_losses(shape, federated, previous, seed):
    clients, batch, actions = shape
    goal = dataclasses.replace(FEDORA, federated_proximal=federated, previous_proximal=previous)
    pi, a = random(clients, batch, actions, seed=seed), random(clients, batch, actions, seed=seed + 1)
    fed, prev = random(clients, batch, actions, seed=seed + 2), random(clients, batch, actions, seed=seed + 3)
    q, decay = random(clients, batch, seed=seed + 4) + 3.0, torch.rand(clients) + 0.1
    has_previous = torch.arange(clients) % 2 == 0
    losses, bc = actor_loss(goal, pi, q, a, decay, fed, prev, has_previous)
    twin_q, target = random(clients, 2, batch, seed=seed + 5), random(clients, batch, seed=seed + 6)
    critic = critic_loss(twin_q, target)
    for c in range(clients):
        alone, alone_bc = actor_loss(
            goal, pi[c], q[c], a[c], float(decay[c]), fed[c], prev[c] if has_previous[c] else None
        )
        torch.testing.assert_close(losses[c], alone)
        torch.testing.assert_close(bc[c], alone_bc)
        torch.testing.assert_close(critic[c], critic_loss(twin_q[c], target[c]))


def test_actor_loss_is_the_papers_formula():
    pi, a, fed, prev = (random(7, 2, seed=s) for s in range(4))
    q = random(7, seed=9)
    goal = dataclasses.replace(FEDORA, federated_proximal=0.7, previous_proximal=0.3, td3bc_alpha=2.5)
    loss, bc = actor_loss(goal, pi, q, a, 0.5, fed, prev)
    lam = 2.5 / q.abs().mean()
    expected = (
        0.5 * (-lam * q.mean() + ((pi - a) ** 2).mean())
        + 0.7 * ((pi - fed) ** 2).mean()
        + 0.3 * ((pi - prev) ** 2).mean()
    )
    torch.testing.assert_close(loss, expected)
    torch.testing.assert_close(bc, ((pi - a) ** 2).mean())


def test_policy_value_leaves_padding_rows_out():
    q1 = torch.tensor([[1.0, 3.0, 100.0], [2.0, 4.0, 6.0]])
    assert policy_value(q1, torch.tensor([2, 3])).tolist() == [2.0, 4.0]
    assert float(policy_value(q1[1])) == 4.0


@pytest.mark.parametrize(
    ("local_decay", "federated", "local", "expected"),
    [(True, 1.0, 0.5, 0.9), (True, 0.5, 0.5, 0.9), (True, 0.4, 0.5, 1.0), (False, 1.0, 0.5, 1.0)],
)
def test_decay_only_when_the_federated_policy_looks_at_least_as_good(local_decay, federated, local, expected):
    goal: LocalObjective = dataclasses.replace(FEDORA, local_decay=local_decay, decay_rate=0.9)
    assert decayed(goal, 1.0, federated, local) == pytest.approx(expected)
