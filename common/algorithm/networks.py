"""TD3 actor and twin critic (Fujimoto et al. 2018), 256-256 ReLU as in the paper's appendix."""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn


def mlp(in_dim: int, hidden_sizes: tuple[int, ...], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = in_dim
    for hidden in hidden_sizes:
        layers += [nn.Linear(width, hidden), nn.ReLU()]
        width = hidden
    layers.append(nn.Linear(width, out_dim))
    return nn.Sequential(*layers)


class ActionScale(nn.Module):
    """Where tanh's (-1, 1) lands: a = center + half_range * tanh(x), per action dimension.

    With no ``low``/``high`` the bound is TD3's one symmetric scalar, and every operation is TD3's own
    scalar one (``max_action * tanh``, ``clamp(-max_action, max_action)``): those numbers stay bitwise
    what they were before per-dimension bounds existed. The bounds are non-persistent buffers: they move
    with ``.to(device)`` but are not in the state dict, so never in a packed vector or a learner's state."""

    low: torch.Tensor
    high: torch.Tensor
    center: torch.Tensor
    half_range: torch.Tensor

    def __init__(
        self, max_action: float, low: tuple[float, ...] | None = None, high: tuple[float, ...] | None = None
    ) -> None:
        super().__init__()
        self.max_action = max_action
        self.symmetric = low is None or high is None
        if low is not None and high is not None:
            low_t, high_t = torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)
            for name, value in (
                ("low", low_t),
                ("high", high_t),
                ("center", (high_t + low_t) / 2),
                ("half_range", (high_t - low_t) / 2),
            ):
                self.register_buffer(name, value, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The unbounded network output -> an action within the bounds."""
        if self.symmetric:
            return self.max_action * torch.tanh(x)
        return self.center + self.half_range * torch.tanh(x)

    def scale(self, noise: torch.Tensor) -> torch.Tensor:
        """Noise in units of the half range (TD3's policy noise is relative to max_action)."""
        return noise * (self.max_action if self.symmetric else self.half_range)

    def clamp(self, actions: torch.Tensor) -> torch.Tensor:
        if self.symmetric:
            return actions.clamp(-self.max_action, self.max_action)
        return torch.clamp(actions, self.low, self.high)


class Actor(nn.Module):
    """Deterministic policy s -> a, tanh-squashed and scaled to the action bounds (see :class:`ActionScale`)."""

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden_sizes: tuple[int, ...],
        max_action: float,
        action_low: tuple[float, ...] | None = None,
        action_high: tuple[float, ...] | None = None,
    ) -> None:
        super().__init__()
        self.net = mlp(obs_dim, hidden_sizes, action_dim)
        self.max_action = max_action
        self.bounds: ActionScale = ActionScale(max_action, action_low, action_high)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.bounds(self.net(observations))

    def last_layers(self, count: int) -> list[nn.Linear]:
        """The last ``count`` linear layers: the client-specific part when the actor is split (HDAFL)."""
        linear = [module for module in self.net if isinstance(module, nn.Linear)]
        return linear[len(linear) - count :] if count > 0 else []


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers evaluated with one batched matmul."""

    def __init__(self, members: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(members, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default initialisation, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        # inputs: [members, batch, in_dim] -> [members, batch, out_dim]
        return torch.baddbmm(self.bias, inputs, self.weight)


class TwinCritic(nn.Module):
    """Q_1, Q_2: (s, a) -> R, two independent MLPs held as one ensemble so both run in one pass."""

    members = 2

    def __init__(self, obs_dim: int, action_dim: int, hidden_sizes: tuple[int, ...]) -> None:
        super().__init__()
        widths = (obs_dim + action_dim, *hidden_sizes, 1)
        self.layers = nn.ModuleList(EnsembleLinear(self.members, a, b) for a, b in zip(widths[:-1], widths[1:]))

    @property
    def ensemble_layers(self) -> list[EnsembleLinear]:
        return cast(list[EnsembleLinear], list(self.layers))  # nn.ModuleList is not generic over its modules

    def forward(self, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Both heads: [2, batch]."""
        x = torch.cat([observations, actions], dim=-1).expand(self.members, -1, -1)
        return ensemble_forward(self.ensemble_layers, x)

    def q1(self, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Only Q_1 (the head TD3 uses for the actor loss and FEDORA for J_i): [batch]."""
        x = torch.cat([observations, actions], dim=-1)
        for index, layer in enumerate(self.ensemble_layers):
            x = torch.addmm(layer.bias[0], x, layer.weight[0])
            if index < len(self.layers) - 1:
                x = torch.relu(x)
        return x.squeeze(-1)


def ensemble_forward(layers: list[EnsembleLinear], x: torch.Tensor) -> torch.Tensor:
    for index, layer in enumerate(layers):
        x = layer(x)
        if index < len(layers) - 1:
            x = torch.relu(x)
    return x.squeeze(-1)
