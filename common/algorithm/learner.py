"""One client's side of FEDORA: K local TD3-BC steps with federated optimism, proximal terms and decay.

The terms themselves (critic target, critic and actor losses, J_i, the decay rule) are
:mod:`common.algorithm.losses`, shared with the batched learner; this module holds one client's
networks, optimisers, sampling and round. The same learner, with the switches off, is plain TD3-BC
(Fed-A, Fed-AC, centralized and individual baselines).
"""

from __future__ import annotations

import copy
import hashlib
import io
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from common.algorithm.adam import FusedAdam
from common.algorithm.device import subnormals_flushed
from common.algorithm.losses import LocalObjective, actor_loss, critic_loss, critic_target, decayed, policy_value
from common.algorithm.networks import ActionScale, Actor, TwinCritic
from common.algorithm.packing import layout_fingerprint, pack, unpack_into
from common.algorithm.report import LocalMetrics, LocalUpdate
from common.data.transitions import TransitionDataset


@dataclass(frozen=True)
class ModelSpec:
    """Everything both ends must agree on to exchange packed vectors."""

    obs_dim: int
    action_dim: int
    max_action: float
    hidden_sizes: tuple[int, ...]
    # Per-dimension bounds; None: the one symmetric bound [-max_action, max_action] on every dimension.
    action_low: tuple[float, ...] | None = None
    action_high: tuple[float, ...] | None = None

    @classmethod
    def bounded(
        cls, obs_dim: int, low: Sequence[float], high: Sequence[float], hidden_sizes: tuple[int, ...]
    ) -> ModelSpec:
        """The spec for the box [low, high]; a symmetric box with one bound is the scalar ``max_action`` spec
        (the same networks, numbers and fingerprints as always)."""
        low_t, high_t = tuple(float(v) for v in low), tuple(float(v) for v in high)
        if len(low_t) != len(high_t) or not low_t or any(not lo < hi for lo, hi in zip(low_t, high_t)):
            raise ValueError(
                f"action bounds low={list(low_t)}, high={list(high_t)}: expected two lists of one "
                "length with low < high on every dimension"
            )
        max_action = max(max(abs(v) for v in low_t), max(abs(v) for v in high_t))
        if all(lo == -max_action and hi == max_action for lo, hi in zip(low_t, high_t)):
            return cls(obs_dim, len(low_t), max_action, tuple(hidden_sizes))
        return cls(obs_dim, len(low_t), max_action, tuple(hidden_sizes), low_t, high_t)

    @property
    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(low, high), one per action dimension."""
        if self.action_low is None or self.action_high is None:
            return (-self.max_action,) * self.action_dim, (self.max_action,) * self.action_dim
        return self.action_low, self.action_high

    def action_scale(self) -> ActionScale:
        return ActionScale(self.max_action, self.action_low, self.action_high)

    def actor(self) -> Actor:
        return Actor(
            self.obs_dim, self.action_dim, self.hidden_sizes, self.max_action, self.action_low, self.action_high
        )

    def critic(self) -> TwinCritic:
        return TwinCritic(self.obs_dim, self.action_dim, self.hidden_sizes)

    def actor_fingerprint(self) -> str:
        return (
            layout_fingerprint("actor", self.obs_dim, self.action_dim, self.hidden_sizes, self.actor())
            + self._bounds_tag()
        )

    def critic_fingerprint(self) -> str:
        return (
            layout_fingerprint("critic", self.obs_dim, self.action_dim, self.hidden_sizes, self.critic())
            + self._bounds_tag()
        )

    def _bounds_tag(self) -> str:
        """Per-dimension bounds change what the networks mean, so both ends must agree on them too; the
        symmetric scalar bound adds nothing (fingerprints of existing checkpoints stay valid)."""
        if self.action_low is None or self.action_high is None:
            return ""
        digest = hashlib.sha256(repr((self.action_low, self.action_high)).encode()).hexdigest()[:8]
        return f"/bounds{digest}"


def initial_vectors(spec: ModelSpec, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The server's pi_fed^1 and Q_fed^1."""
    torch.manual_seed(seed)
    return pack(spec.actor()), pack(spec.critic())


def transition_rows(dataset: TransitionDataset) -> np.ndarray:
    """D_i as one [N, width] table, each row (s, a, r, s', done) side by side (:func:`row_split` cuts it)."""
    columns = [
        dataset.observations,
        dataset.actions,
        dataset.rewards[:, None],
        dataset.next_observations,
        dataset.terminals[:, None],
    ]
    return np.concatenate(columns, axis=1)


def row_split(dataset: TransitionDataset) -> list[int]:
    """The widths of s, a, r, s' and done in a row of :func:`transition_rows`."""
    return [dataset.obs_dim, dataset.action_dim, 1, dataset.obs_dim, 1]


class DeviceDataset:
    """D_i as one [N, width] tensor on the training device; sampling never leaves the device. Batches are
    uniform with replacement, or drawn with ``probabilities`` (one per transition) when given."""

    def __init__(
        self, dataset: TransitionDataset, device: torch.device, probabilities: np.ndarray | None = None
    ) -> None:
        self.obs_dim, self.action_dim = dataset.obs_dim, dataset.action_dim
        self.rows = torch.as_tensor(transition_rows(dataset), dtype=torch.float32, device=device)
        self.observations = self.rows[:, : self.obs_dim]
        self.size = int(self.rows.shape[0])
        self.split = row_split(dataset)
        self.mean_reward = float(np.mean(dataset.rewards, dtype=np.float64))
        if probabilities is not None and probabilities.shape != (self.size,):
            raise ValueError(f"probabilities: expected one per transition ({self.size}), got {probabilities.shape}")
        self.probabilities = None if probabilities is None else torch.as_tensor(probabilities, device=device)

    def sample(self, batch_size: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        """Indices plus (s, a, r, s', done) for one batch, drawn with replacement."""
        if self.probabilities is None:
            indices = torch.randint(self.size, (batch_size,), generator=generator, device=self.rows.device)
        else:
            indices = torch.multinomial(self.probabilities, batch_size, replacement=True, generator=generator)
        s, a, r, s2, d = torch.split(self.rows[indices], self.split, dim=1)
        return indices, s, a, r.squeeze(1), s2, d.squeeze(1)


class LocalLearner:
    """Client i's actor, critic, targets and optimisers, and the state FEDORA keeps across rounds."""

    def __init__(
        self,
        spec: ModelSpec,
        objective: LocalObjective,
        dataset: TransitionDataset,
        actor_lr: float,
        critic_lr: float,
        device: torch.device,
        seed: int,
        sampling_probabilities: np.ndarray | None = None,
    ) -> None:
        if dataset.obs_dim != spec.obs_dim or dataset.action_dim != spec.action_dim:
            raise ValueError(
                f"dataset has obs_dim={dataset.obs_dim}, action_dim={dataset.action_dim}; "
                f"the model expects obs_dim={spec.obs_dim}, action_dim={spec.action_dim}"
            )
        self.spec, self.objective, self.device = spec, objective, device
        self.data = DeviceDataset(dataset, device, sampling_probabilities)
        torch.manual_seed(seed)
        self.actor = spec.actor().to(device)
        self.critic = spec.critic().to(device)
        self.action_scale = spec.action_scale().to(device)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        # Frozen copies of this round's pi_fed, Q_fed and of pi_prev; reloaded in place each round.
        self.federated_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.federated_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.previous_actor = copy.deepcopy(self.actor).requires_grad_(False)
        # fused: one kernel for all parameters instead of a dozen small ops each (CPU and CUDA)
        self.actor_optimizer = FusedAdam(list(self.actor.parameters()), actor_lr)
        self.critic_optimizer = FusedAdam(list(self.critic.parameters()), critic_lr)
        self.generator = torch.Generator(device=device)
        self.generator.manual_seed(seed)
        self.decay = 1.0  # weight on L_local; multiplied by delta when the federation looks better
        self.total_steps = 0
        self.rounds_done = 0
        self.has_previous_actor = False

    # --- one federation round (Algorithm 1) ---

    def run_round(
        self, federated_actor: np.ndarray, federated_critic: np.ndarray | None, local_steps: int
    ) -> LocalUpdate:
        """Start from pi_fed (and Q_fed unless the critic stays local), train, measure, decay."""
        unpack_into(self.federated_actor, federated_actor)
        self.start_actor_from(federated_actor)
        if federated_critic is not None:
            unpack_into(self.federated_critic, federated_critic)
            unpack_into(self.critic, federated_critic)
        else:  # Fed-A: the critic never leaves the client; Q_fed is simply the local critic
            self.federated_critic.load_state_dict(self.critic.state_dict())
        if self.rounds_done == 0:
            self.target_actor.load_state_dict(self.actor.state_dict())
            self.target_critic.load_state_dict(self.critic.state_dict())
        federated_policy_value = self.policy_value(self.federated_actor, self.federated_critic)
        losses = self.train(local_steps)
        policy_value = self.policy_value(self.actor, self.critic)
        self.decay = decayed(self.objective, self.decay, federated_policy_value, policy_value)
        self.previous_actor.load_state_dict(self.actor.state_dict())
        self.has_previous_actor = True
        self.rounds_done += 1
        metrics = LocalMetrics(
            policy_value=policy_value,
            federated_policy_value=federated_policy_value,
            local_decay=self.decay,
            local_steps=local_steps,
            dataset_mean_reward=self.data.mean_reward,
            **losses,
        )
        return LocalUpdate(pack(self.actor), pack(self.critic), metrics)

    def start_actor_from(self, federated_actor: np.ndarray) -> None:
        """pi_i <- pi_fed, except the client-specific last layers (HDAFL), which keep their local weights
        from the previous round (in round one they too start from pi_fed)."""
        personal = self.actor.last_layers(self.objective.personal_actor_layers) if self.rounds_done else []
        kept = [copy.deepcopy(layer.state_dict()) for layer in personal]
        unpack_into(self.actor, federated_actor)
        for layer, state in zip(personal, kept):
            layer.load_state_dict(state)

    @torch.no_grad()
    def policy_value(self, actor: Actor, critic: TwinCritic) -> float:
        """J = mean over all local states of Q_1(s, pi(s))."""
        states = self.data.observations
        return float(policy_value(critic.q1(states, actor(states))))

    # --- K local steps of TD3-BC with FEDORA's terms ---

    @subnormals_flushed()
    def train(self, steps: int) -> dict[str, float]:
        with torch.no_grad():  # pi_fed and pi_prev are fixed for the round: evaluate them once on D_i
            states = self.data.observations
            federated_actions = self.federated_actor(states) if self.objective.federated_proximal > 0 else None
            previous_actions = (
                self.previous_actor(states)
                if self.has_previous_actor and self.objective.previous_proximal > 0
                else None
            )
        totals = torch.zeros(3, device=self.device)  # critic loss, actor loss, bc loss
        actor_updates = 0
        for _ in range(steps):
            indices, s, a, r, s2, done = self.data.sample(self.objective.batch_size, self.generator)
            totals[0] += self.critic_step(s, a, r, s2, done)
            self.total_steps += 1
            if self.total_steps % self.objective.policy_delay == 0:
                actor_loss, bc_loss = self.actor_step(
                    s, a, _rows(federated_actions, indices), _rows(previous_actions, indices)
                )
                totals[1] += actor_loss
                totals[2] += bc_loss
                actor_updates += 1
                self.soft_update_targets()
        critic_loss, actor_loss, bc_loss = (
            totals / torch.tensor([max(steps, 1), max(actor_updates, 1), max(actor_updates, 1)], device=self.device)
        ).tolist()
        return {"critic_loss": critic_loss, "actor_loss": actor_loss, "bc_loss": bc_loss}

    def critic_target(self, r: torch.Tensor, s2: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        noise = torch.randn(s2.shape[0], self.spec.action_dim, generator=self.generator, device=self.device)
        return critic_target(
            self.objective,
            self.action_scale,
            r,
            s2,
            done,
            noise,
            self.target_actor,
            self.target_critic,
            self.federated_critic,
        )

    def critic_step(
        self, s: torch.Tensor, a: torch.Tensor, r: torch.Tensor, s2: torch.Tensor, done: torch.Tensor
    ) -> torch.Tensor:
        with torch.no_grad():
            target = self.critic_target(r, s2, done)
        loss = critic_loss(self.critic(s, a), target)
        self.critic_optimizer.zero_grad()
        loss.backward()
        self.critic_optimizer.step()
        return loss.detach()

    def actor_loss(
        self,
        s: torch.Tensor,
        a: torch.Tensor,
        federated_actions: torch.Tensor | None,
        previous_actions: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.actor(s)
        return actor_loss(
            self.objective, actions, self.critic.q1(s, actions), a, self.decay, federated_actions, previous_actions
        )

    def actor_step(
        self,
        s: torch.Tensor,
        a: torch.Tensor,
        federated_actions: torch.Tensor | None,
        previous_actions: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        self.critic.requires_grad_(False)  # the actor loss differentiates through Q_1, not into its weights
        try:
            loss, bc = self.actor_loss(s, a, federated_actions, previous_actions)
            self.actor_optimizer.zero_grad()
            loss.backward()
        finally:
            self.critic.requires_grad_(True)
        self.actor_optimizer.step()
        return loss.detach(), bc.detach()

    @torch.no_grad()
    def soft_update_targets(self) -> None:
        tau = self.objective.tau
        for online, target in ((self.actor, self.target_actor), (self.critic, self.target_critic)):
            torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)

    # --- persistence across rounds (Flower rebuilds the client object for every message) ---

    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_actor": self.target_actor.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "previous_actor": self.previous_actor.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "generator": self.generator.get_state(),
            "decay": self.decay,
            "total_steps": self.total_steps,
            "rounds_done": self.rounds_done,
            "has_previous_actor": self.has_previous_actor,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in (
            "actor",
            "critic",
            "target_actor",
            "target_critic",
            "previous_actor",
            "actor_optimizer",
            "critic_optimizer",
        ):
            getattr(self, name).load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        self.decay = float(state["decay"])
        self.total_steps = int(state["total_steps"])
        self.rounds_done = int(state["rounds_done"])
        self.has_previous_actor = bool(state["has_previous_actor"])

    def state_bytes(self) -> bytes:
        buffer = io.BytesIO()
        torch.save(self.state_dict(), buffer)
        return buffer.getvalue()

    def load_state_bytes(self, payload: bytes) -> None:
        self.load_state_dict(torch.load(io.BytesIO(payload), map_location=self.device, weights_only=True))


def _rows(table: torch.Tensor | None, indices: torch.Tensor) -> torch.Tensor | None:
    return None if table is None else table[indices]


def local_steps_per_round(local_epochs: int, batch_size: int, dataset_size: int) -> int:
    """K = local_epochs * floor(|D_i| / batch); at least one step per epoch for tiny datasets."""
    return local_epochs * max(1, dataset_size // batch_size)
