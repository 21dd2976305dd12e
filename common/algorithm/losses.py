"""The terms of FEDORA's local update, written once for both learners.

Every function takes tensors whose leading axes, if any, are clients: the single learner
(:mod:`common.algorithm.learner`) calls them with one client's tensors, the batched learner
(:mod:`common.algorithm.batched`) with C clients stacked, and every reduction runs over the trailing
(batch, action) axes. Equation names refer to the paper (Rengarajan et al., NeurIPS 2024): the critic
target (eq. critic_update) with Q~ = max(Q_i, Q_fed), the actor loss (eq. actor_loss_update), the decay
rule of "Decaying the Influence of Local Data", and J_i, the value a client reports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from common.algorithm.networks import ActionScale

Policy = Callable[[torch.Tensor], torch.Tensor]  # s [..., B, obs] -> pi(s) [..., B, act]
TwinQ = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (s, a) -> both heads [..., 2, B]


@dataclass(frozen=True)
class LocalObjective:
    """The terms of the local update; FEDORA and every baseline are settings of these."""

    optimistic_critic: bool
    federated_proximal: float  # alpha_fed
    previous_proximal: float  # alpha_prev
    local_decay: bool
    decay_rate: float  # delta
    personal_actor_layers: int  # last k actor layers kept local, never taken from pi_fed (HDAFL); 0 = none
    td3bc_alpha: float
    discount: float
    tau: float
    policy_noise: float
    noise_clip: float
    policy_delay: int
    batch_size: int


def critic_target(
    objective: LocalObjective,
    bounds: ActionScale,
    r: torch.Tensor,
    s2: torch.Tensor,
    done: torch.Tensor,
    noise: torch.Tensor,
    target_actor: Policy,
    target_critic: TwinQ,
    federated_critic: TwinQ,
) -> torch.Tensor:
    """r + gamma (1 - d) Q~(s', a~), a~ TD3's smoothed target action (``noise`` standard normal);
    Q~ = max(min target twin, min federated twin) when optimistic, the min target twin otherwise. The noise
    is in units of each dimension's half range and a~ is clamped to the bounds."""
    noise = bounds.scale((noise * objective.policy_noise).clamp(-objective.noise_clip, objective.noise_clip))
    next_actions = bounds.clamp(target_actor(s2) + noise)
    next_value = target_critic(s2, next_actions).min(dim=-2).values
    if objective.optimistic_critic:
        next_value = torch.maximum(next_value, federated_critic(s2, next_actions).min(dim=-2).values)
    return r + objective.discount * (1.0 - done) * next_value


def critic_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """mse(Q_1, y) + mse(Q_2, y), as TD3: ``q`` [..., 2, B], ``target`` [..., B] -> [...]."""
    return ((q - target.unsqueeze(-2)) ** 2).mean(dim=-1).sum(dim=-1)


def actor_loss(
    objective: LocalObjective,
    actions: torch.Tensor,
    q: torch.Tensor,
    dataset_actions: torch.Tensor,
    decay: float | torch.Tensor,
    federated_actions: torch.Tensor | None,
    previous_actions: torch.Tensor | None,
    has_previous_actor: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """decay * (-lambda Q_1(s, pi(s)) + ||pi(s) - a||^2) + alpha_fed ||pi(s) - pi_fed(s)||^2
    + alpha_prev ||pi(s) - pi_prev(s)||^2, and the behaviour-cloning term alone.

    ``actions`` = pi(s) [..., B, act], ``q`` = Q_1(s, pi(s)) [..., B]; lambda = alpha / mean |Q| (TD3-BC),
    held constant. ``has_previous_actor`` [...] switches the previous-policy term off per client (a client's
    first round has no pi_prev)."""
    lam = objective.td3bc_alpha / q.abs().mean(dim=-1).detach()
    bc = mean_squared_error(actions, dataset_actions)
    loss = decay * (-lam * q.mean(dim=-1) + bc)
    if objective.federated_proximal > 0 and federated_actions is not None:
        loss = loss + objective.federated_proximal * mean_squared_error(actions, federated_actions)
    if objective.previous_proximal > 0 and previous_actions is not None:
        previous = mean_squared_error(actions, previous_actions)
        if has_previous_actor is not None:
            previous = torch.where(has_previous_actor, previous, 0.0)
        loss = loss + objective.previous_proximal * previous
    return loss, bc


def mean_squared_error(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The mean of (x - y)^2 over the trailing (batch, action) axes, one per client.

    One client's goes through ``F.mse_loss``, whose backward rounds differently from the elementwise
    form's: it keeps the single learner's numbers bitwise those of the authors' TD3-BC."""
    if x.dim() == 2:
        return F.mse_loss(x, y)
    return ((x - y) ** 2).mean(dim=(-2, -1))


def policy_value(q1: torch.Tensor, sizes: torch.Tensor | None = None) -> torch.Tensor:
    """J = mean over the client's states of Q_1(s, pi(s)); ``q1`` [..., N]. With ``sizes`` [...], client c's
    rows from sizes[c] on are padding and left out."""
    if sizes is None:
        return q1.mean(dim=-1)
    valid = torch.arange(q1.shape[-1], device=q1.device) < sizes.unsqueeze(-1)
    return (q1 * valid).sum(dim=-1) / sizes


def decayed(objective: LocalObjective, decay: float, federated_policy_value: float, policy_value: float) -> float:
    """The weight on L_local after a round: multiplied by delta when the federated policy looks at least as
    good as the local one (J_fed >= J_i), unchanged otherwise."""
    if objective.local_decay and federated_policy_value >= policy_value:
        return decay * objective.decay_rate
    return decay
