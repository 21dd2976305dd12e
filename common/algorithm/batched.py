"""C clients' local FEDORA updates as one batched computation: the same algorithm as :class:`LocalLearner`.

Every network of every client is held stacked, weights ``[C, in, out]`` (twin critics ``[2C, in, out]``,
client c's heads at rows 2c and 2c+1), and each layer of all C clients is one ``baddbmm``. Per-client
state stays per client: each client's own generator draws its batch indices and target noise in the
same order as its single learner would, and its own decay, step counters, Adam step, J_i and decay
decision. Clients may hold different |D_i| and run different K (a client whose K is done, or whose
policy-delay phase skips an actor update, is masked out of that update: its weights, moments and
targets do not move). The state a round starts from and ends with is :class:`LocalLearner`'s own
``state_dict`` per client, so the two learners are interchangeable round by round.

The terms of the update (critic target, losses, J_i, decay) are :mod:`common.algorithm.losses`, the
single learner's own, called over the leading client axis.

``precision="bf16"`` runs the matmuls under CPU/CUDA autocast in bfloat16; weights, Adam moments,
targets and their soft updates, critic outputs, TD targets and losses stay float32.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch

from common.algorithm.adam import BETAS, EPSILON
from common.algorithm.device import subnormals_flushed
from common.algorithm.learner import LocalLearner, ModelSpec, row_split, transition_rows
from common.algorithm.losses import LocalObjective, actor_loss, critic_loss, critic_target, decayed, policy_value
from common.algorithm.report import LocalMetrics, LocalUpdate
from common.data.transitions import TransitionDataset

PRECISIONS = ("fp32", "bf16")
THREAD_POLL_STEPS = 10  # how often a round asks ``thread_poll`` whether the host's load changed


class StackedMLP:
    """``members`` independent ReLU MLPs as lists of stacked weight and bias tensors."""

    def __init__(self, weights: list[torch.Tensor], biases: list[torch.Tensor]) -> None:
        self.weights, self.biases = weights, biases  # [M, in, out], [M, 1, out]

    def parameters(self) -> list[torch.Tensor]:
        return [t for pair in zip(self.weights, self.biases) for t in pair]

    def forward(self, x: torch.Tensor, detach: bool = False, heads: slice | None = None) -> torch.Tensor:
        """x: [M, B, in] -> [M, B, out]; ``heads`` picks rows of the member axis (q1: every second)."""
        last = len(self.weights) - 1
        for index, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            if heads is not None:
                weight, bias = weight[heads], bias[heads]
            if detach:
                weight, bias = weight.detach(), bias.detach()
            x = torch.baddbmm(bias, x, weight)
            if index < last:
                x = x.relu_()  # in place: baddbmm's backward needs its inputs, not its output
        return x

    def clone(self, requires_grad: bool = False) -> StackedMLP:
        return StackedMLP(
            [w.detach().clone().requires_grad_(requires_grad) for w in self.weights],
            [b.detach().clone().requires_grad_(requires_grad) for b in self.biases],
        )

    @torch.no_grad()
    def copy_(self, other: StackedMLP, members: torch.Tensor | None = None) -> None:
        """Copy ``other``'s weights in place, for every member or those where ``members`` is True."""
        for mine, theirs in zip(self.parameters(), other.parameters()):
            if members is None:
                mine.copy_(theirs)
            else:
                mine.copy_(torch.where(members.view(-1, 1, 1), theirs, mine))


class StackedAdam:
    """Adam over stacked parameters with a step count per member: torch's fused kernel (the single learner's
    :class:`FusedAdam`) over each member's views, so a member's update is its single learner's, and a member
    left out of a step does not move."""

    def __init__(
        self,
        parameters: list[torch.Tensor],
        lr: float,
        steps: list[torch.Tensor],
        moments: list[tuple[torch.Tensor, torch.Tensor]],
    ) -> None:
        self.parameters, self.lr, self.steps, self.moments = parameters, lr, steps, moments  # steps: M 0-d float32
        # Each member's views of its weights and moments, made once: only the gradients are new at every step.
        self.member_views = [
            [(parameter[m], first[m], second[m]) for parameter, (first, second) in zip(parameters, moments)]
            for m in range(len(steps))
        ]

    @torch.no_grad()
    def step(self, members: Sequence[int] | None) -> None:
        """One update of ``members`` (indices on the member axis; all when None)."""
        chosen = range(len(self.steps)) if members is None else members
        steps = [self.steps[m] for m in chosen]
        torch._foreach_add_(steps, 1)
        views: tuple[list[torch.Tensor], ...] = ([], [], [], [], [])
        for index, parameter in enumerate(self.parameters):
            assert parameter.grad is not None, "a stacked parameter without a gradient: step() before backward()"
            gradient = parameter.grad.contiguous()  # the kernel reads raw memory, in the parameter's layout
            for m, step in zip(chosen, steps):
                weight, first, second = self.member_views[m][index]
                for view, tensor in zip(views, (weight, gradient[m], first, second, step)):
                    view.append(tensor)
            parameter.grad = None
        weights, gradients, firsts, seconds, counts = views
        torch._fused_adam_(
            weights,
            gradients,
            firsts,
            seconds,
            [],
            counts,
            amsgrad=False,
            lr=self.lr,
            beta1=BETAS[0],
            beta2=BETAS[1],
            weight_decay=0.0,
            eps=EPSILON,
            maximize=False,
        )


class BatchedLearner:
    """The local update of C clients at once; see the module docstring."""

    def __init__(
        self,
        spec: ModelSpec,
        objective: LocalObjective,
        datasets: Sequence[TransitionDataset],
        actor_lr: float,
        critic_lr: float,
        device: torch.device,
        seeds: Sequence[int],
        states: Sequence[dict[str, Any] | None] | None = None,
        precision: str = "fp32",
        thread_poll: Callable[[], int | None] | None = None,
    ) -> None:
        """``thread_poll``, asked every ``THREAD_POLL_STEPS`` local steps, returns the CPU threads the steps that
        follow should use, or None to keep them (:meth:`~common.algorithm.device.ThreadBudget.poll`)."""
        if precision not in PRECISIONS:
            raise ValueError(f"precision {precision!r}; expected one of {', '.join(PRECISIONS)}")
        self.spec, self.objective, self.device, self.precision = spec, objective, device, precision
        self.thread_poll = thread_poll
        self.count = len(datasets)
        self.action_scale = spec.action_scale().to(device)
        self.actor_lr, self.critic_lr = actor_lr, critic_lr
        saved = list(states) if states is not None else [None] * self.count
        # A client without saved state starts as its LocalLearner would (same seed, same initial networks).
        starts = [
            state
            if state is not None
            else LocalLearner(spec, objective, dataset, actor_lr, critic_lr, device, seed).state_dict()
            for state, dataset, seed in zip(saved, datasets, seeds)
        ]
        self.dataset_sizes = [len(d) for d in datasets]
        self.sizes = torch.tensor(self.dataset_sizes, device=device)
        self.mean_rewards = [float(np.mean(d.rewards, dtype=np.float64)) for d in datasets]
        self.rows, self.split = _stack_rows(datasets, device)
        self.observations = self.rows[:, :, : spec.obs_dim]
        self.load_state_dicts(starts)

    # --- state: LocalLearner's state_dict, one per client ---

    def load_state_dicts(self, states: Sequence[dict[str, Any]]) -> None:
        device = self.device
        self.actor = _stack_actor([s["actor"] for s in states], device, requires_grad=True)
        self.critic = _stack_critic([s["critic"] for s in states], device, requires_grad=True)
        self.target_actor = _stack_actor([s["target_actor"] for s in states], device)
        self.target_critic = _stack_critic([s["target_critic"] for s in states], device)
        self.previous_actor = _stack_actor([s["previous_actor"] for s in states], device)
        self.federated_actor = self.actor.clone()
        self.federated_critic = self.critic.clone()
        self.actor_optimizer = _stack_adam(self.actor, [s["actor_optimizer"] for s in states], self.actor_lr, 1)
        self.critic_optimizer = _stack_adam(self.critic, [s["critic_optimizer"] for s in states], self.critic_lr, 2)
        self.generators = []
        for state in states:
            generator = torch.Generator(device=device)
            generator.set_state(state["generator"])
            self.generators.append(generator)
        self.decay = [float(s["decay"]) for s in states]  # Python floats, as LocalLearner keeps them
        self.optimizer_groups = [
            (s["actor_optimizer"]["param_groups"], s["critic_optimizer"]["param_groups"]) for s in states
        ]
        self.total_steps = [int(s["total_steps"]) for s in states]
        self.rounds_done = [int(s["rounds_done"]) for s in states]
        self.has_previous_actor = torch.tensor([bool(s["has_previous_actor"]) for s in states], device=device)

    def state_dicts(self) -> list[dict[str, Any]]:
        return [self.state_dict(c) for c in range(self.count)]

    def state_dict(self, client: int) -> dict[str, Any]:
        return {
            "actor": _actor_state(self.actor, client),
            "critic": _critic_state(self.critic, client),
            "target_actor": _actor_state(self.target_actor, client),
            "target_critic": _critic_state(self.target_critic, client),
            "previous_actor": _actor_state(self.previous_actor, client),
            "actor_optimizer": _adam_state(self.actor_optimizer, client, 1, self.optimizer_groups[client][0]),
            "critic_optimizer": _adam_state(self.critic_optimizer, client, 2, self.optimizer_groups[client][1]),
            "generator": self.generators[client].get_state(),
            "decay": self.decay[client],
            "total_steps": self.total_steps[client],
            "rounds_done": self.rounds_done[client],
            "has_previous_actor": bool(self.has_previous_actor[client]),
        }

    # --- one federation round for all C clients (Algorithm 1) ---

    def run_round(
        self, federated_actor: np.ndarray, federated_critic: np.ndarray | None, local_steps: Sequence[int]
    ) -> list[LocalUpdate]:
        """Each client starts from pi_fed (and Q_fed unless the critic stays local), trains its own K, is
        measured and decays, exactly as :meth:`LocalLearner.run_round`. The vectors are one pi_fed (Q_fed)
        for every client, [n], or one per client, [C, n], when the clients belong to different federations
        (the runs of a grid trained together)."""
        first_round = torch.tensor([done == 0 for done in self.rounds_done], device=self.device)
        _fill_actor(self.federated_actor, federated_actor, self.device)
        personal = self.objective.personal_actor_layers
        keep = (
            [
                (w.detach().clone(), b.detach().clone())
                for w, b in zip(
                    self.actor.weights[len(self.actor.weights) - personal :],
                    self.actor.biases[len(self.actor.biases) - personal :],
                )
            ]
            if personal
            else []
        )
        self.actor.copy_(self.federated_actor)
        for (weight, bias), (kept_weight, kept_bias) in zip(
            zip(
                self.actor.weights[len(self.actor.weights) - personal :],
                self.actor.biases[len(self.actor.biases) - personal :],
            ),
            keep,
        ):
            with torch.no_grad():  # HDAFL: the client-specific last layers keep their local weights after round 1
                weight.copy_(torch.where(first_round.view(-1, 1, 1), weight, kept_weight))
                bias.copy_(torch.where(first_round.view(-1, 1, 1), bias, kept_bias))
        if federated_critic is not None:
            _fill_critic(self.federated_critic, federated_critic, self.device)
            self.critic.copy_(self.federated_critic)
        else:  # Fed-A: the critic never leaves the client; Q_fed is simply the local critic
            self.federated_critic.copy_(self.critic)
        self.target_actor.copy_(self.actor, first_round)
        self.target_critic.copy_(self.critic, first_round.repeat_interleave(2))
        federated_values = self.policy_values(self.federated_actor, self.federated_critic)
        losses = self.train(list(local_steps))
        values = self.policy_values(self.actor, self.critic)
        updates = []
        for client in range(self.count):
            self.decay[client] = decayed(self.objective, self.decay[client], federated_values[client], values[client])
            self.rounds_done[client] += 1
            metrics = LocalMetrics(
                policy_value=values[client],
                federated_policy_value=federated_values[client],
                local_decay=self.decay[client],
                local_steps=int(local_steps[client]),
                dataset_mean_reward=self.mean_rewards[client],
                **{name: values_[client] for name, values_ in losses.items()},
            )
            updates.append(LocalUpdate(_pack_actor(self.actor, client), _pack_critic(self.critic, client), metrics))
        self.previous_actor.copy_(self.actor)
        self.has_previous_actor[:] = True
        return updates

    @torch.no_grad()
    def policy_values(self, actor: StackedMLP, critic: StackedMLP) -> list[float]:
        """J_c = mean over client c's own states of Q_1(s, pi(s)) (padding rows excluded)."""
        with self.autocast():
            q1 = self.q1(critic, self.observations, self.act(actor, self.observations))
        values: list[float] = policy_value(q1, self.sizes).tolist()
        return values

    # --- K local steps for every client ---

    def rethread(self) -> None:
        assert self.thread_poll is not None
        threads = self.thread_poll()
        if threads is not None and threads != torch.get_num_threads():
            torch.set_num_threads(threads)

    @subnormals_flushed()
    def train(self, steps: list[int]) -> dict[str, list[float]]:
        objective = self.objective
        with torch.no_grad(), self.autocast():  # pi_fed and pi_prev are fixed for the round: evaluate them once
            federated_actions = (
                self.act(self.federated_actor, self.observations) if objective.federated_proximal > 0 else None
            )
            previous_actions = (
                self.act(self.previous_actor, self.observations)
                if objective.previous_proximal > 0 and bool(self.has_previous_actor.any())
                else None
            )
        critic_totals = torch.zeros(self.count, device=self.device)
        actor_totals = torch.zeros(2, self.count, device=self.device)  # actor loss, bc loss
        actor_updates = torch.zeros(self.count, device=self.device)
        # Which clients step and which update their actor at each step is known before the round: decided here on
        # the host, so the loop never waits on the device (on CUDA every such read is a synchronization).
        active_schedule, update_schedule = self.schedule(steps)
        active_masks = torch.tensor(active_schedule, dtype=torch.bool, device=self.device).view(-1, self.count)
        update_masks = torch.tensor(update_schedule, dtype=torch.bool, device=self.device).view(-1, self.count)
        decay = torch.tensor(self.decay, dtype=torch.float32, device=self.device)  # each client's, fixed for the round
        clients = torch.arange(self.count, device=self.device)
        for step, (active, update) in enumerate(zip(active_schedule, update_schedule)):
            if self.thread_poll is not None and step % THREAD_POLL_STEPS == 0:
                self.rethread()
            indices = self.sample_indices(active)
            rows = self.rows[clients[:, None], indices]
            s, a, r, s2, done = torch.split(rows, self.split, dim=2)
            active_mask = active_masks[step]
            critic_loss = self.critic_step(s, a, r.squeeze(2), s2, done.squeeze(2), active, active_mask)
            critic_totals += torch.where(active_mask, critic_loss, 0.0)
            if any(update):
                update_mask = update_masks[step]
                actor_loss, bc_loss = self.actor_step(
                    s,
                    a,
                    _rows(federated_actions, indices),
                    _rows(previous_actions, indices),
                    decay,
                    update,
                    update_mask,
                )
                actor_totals += torch.where(update_mask, torch.stack([actor_loss, bc_loss]), 0.0)
                actor_updates += update_mask
                self.soft_update_targets(update_mask)
        for client, count in enumerate(steps):
            self.total_steps[client] += count
        critic_loss = critic_totals / torch.tensor(steps, device=self.device).clamp(min=1)
        actor_loss, bc_loss = actor_totals / actor_updates.clamp(min=1)
        return {"critic_loss": critic_loss.tolist(), "actor_loss": actor_loss.tolist(), "bc_loss": bc_loss.tolist()}

    def schedule(self, steps: list[int]) -> tuple[list[list[bool]], list[list[bool]]]:
        """Per step, which clients take it (client c the first K_c) and which of those update their actor
        (TD3's delay counts each client's own total steps, across rounds)."""
        delay = self.objective.policy_delay
        active = [[step < count for count in steps] for step in range(max(steps, default=0))]
        update = [
            [on and (done + step + 1) % delay == 0 for on, done in zip(row, self.total_steps)]
            for step, row in enumerate(active)
        ]
        return active, update

    def sample_indices(self, active: list[bool]) -> torch.Tensor:
        """Each active client's batch from its own generator, as its single learner draws it; [C, B]."""
        batch = self.objective.batch_size
        rows = []
        for client, generator in enumerate(self.generators):
            if active[client]:
                rows.append(
                    torch.randint(self.dataset_sizes[client], (batch,), generator=generator, device=self.device)
                )
            else:
                rows.append(torch.zeros(batch, dtype=torch.long, device=self.device))
        return torch.stack(rows)

    def target_noise(self, active: list[bool]) -> torch.Tensor:
        shape = (self.objective.batch_size, self.spec.action_dim)
        return torch.stack(
            [
                torch.randn(shape, generator=generator, device=self.device)
                if active[client]
                else torch.zeros(shape, device=self.device)
                for client, generator in enumerate(self.generators)
            ]
        )

    def critic_target(self, r: torch.Tensor, s2: torch.Tensor, done: torch.Tensor, active: list[bool]) -> torch.Tensor:
        with self.autocast():
            return critic_target(
                self.objective,
                self.action_scale,
                r,
                s2,
                done,
                self.target_noise(active),
                functools.partial(self.act, self.target_actor),
                functools.partial(self.twin, self.target_critic),
                functools.partial(self.twin, self.federated_critic),
            )

    def critic_step(
        self,
        s: torch.Tensor,
        a: torch.Tensor,
        r: torch.Tensor,
        s2: torch.Tensor,
        done: torch.Tensor,
        active: list[bool],
        active_mask: torch.Tensor,
    ) -> torch.Tensor:
        with torch.no_grad():
            target = self.critic_target(r, s2, done, active)
        with self.autocast():
            losses = critic_loss(self.twin(self.critic, s, a), target)  # [C]
        losses.sum().backward()  # clients' parameters are disjoint: each gets its own loss's gradient
        self.critic_optimizer.step(None if all(active) else _members(active, 2))
        return losses.detach()

    def actor_step(
        self,
        s: torch.Tensor,
        a: torch.Tensor,
        federated_actions: torch.Tensor | None,
        previous_actions: torch.Tensor | None,
        decay: torch.Tensor,
        chosen: list[bool],
        update: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Each client's actor loss (no gradient reaches the critic); only the clients in ``update`` step."""
        with self.autocast():
            actions = self.act(self.actor, s)
            q = self.q1(self.critic, s, actions)
        losses, bc = actor_loss(
            self.objective, actions, q, a, decay, federated_actions, previous_actions, self.has_previous_actor
        )
        torch.where(update, losses, 0.0).sum().backward()
        self.actor_optimizer.step(None if all(chosen) else _members(chosen, 1))
        return losses.detach(), bc.detach()

    @torch.no_grad()
    def soft_update_targets(self, update: torch.Tensor) -> None:
        tau = self.objective.tau
        for online, target, members in (
            (self.actor, self.target_actor, update),
            (self.critic, self.target_critic, update.repeat_interleave(2)),
        ):
            weight = (tau * members.to(torch.float32)).view(-1, 1, 1)
            for mine, theirs in zip(target.parameters(), online.parameters()):
                mine.lerp_(theirs, weight)

    # --- the networks, batched over clients ---

    def act(self, actor: StackedMLP, observations: torch.Tensor) -> torch.Tensor:
        """pi(s) of every client in float32: [C, B, act]."""
        return self.action_scale(actor.forward(observations)).float()

    def twin(self, critic: StackedMLP, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Both heads of every client in float32: [C, 2, B]."""
        x = torch.cat([observations, actions], dim=-1)
        count, batch, width = x.shape
        x = x[:, None].expand(count, 2, batch, width).reshape(2 * count, batch, width)
        return critic.forward(x).view(count, 2, batch).float()

    def q1(self, critic: StackedMLP, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q_1 of every client in float32, [C, B], through detached weights: the actor loss differentiates
        through Q_1 into pi, never into the critic."""
        x = torch.cat([observations, actions], dim=-1)
        return critic.forward(x, detach=True, heads=slice(0, None, 2)).squeeze(-1).float()

    @contextlib.contextmanager
    def autocast(self) -> Iterator[None]:
        if self.precision == "bf16":
            with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16):
                yield
        else:
            yield


# --- conversions between LocalLearner's per-client modules and the stacked tensors ---


def _members(clients: list[bool], rows: int) -> list[int]:
    """The member-axis indices of the clients marked True, each client owning ``rows`` members."""
    return [rows * client + row for client, on in enumerate(clients) if on for row in range(rows)]


def _rows(table: torch.Tensor | None, indices: torch.Tensor) -> torch.Tensor | None:
    if table is None:
        return None
    return table[torch.arange(table.shape[0], device=table.device)[:, None], indices]


def _stack_rows(datasets: Sequence[TransitionDataset], device: torch.device) -> tuple[torch.Tensor, list[int]]:
    """Every client's D_i as one zero-padded [C, N_max, width] tensor (padding rows are never sampled)."""
    largest = max(len(d) for d in datasets)
    split = row_split(datasets[0])
    rows = torch.zeros(len(datasets), largest, sum(split), device=device)
    for client, dataset in enumerate(datasets):
        rows[client, : len(dataset)] = torch.as_tensor(transition_rows(dataset), dtype=torch.float32)
    return rows, split


def _linear_keys(state: dict[str, torch.Tensor]) -> list[str]:
    return sorted({key.rsplit(".", 1)[0] for key in state}, key=lambda k: int(k.split(".")[-1]))


def _stack_actor(
    states: list[dict[str, torch.Tensor]], device: torch.device, requires_grad: bool = False
) -> StackedMLP:
    """nn.Linear weights are [out, in]: stacked transposed, [C, in, out]."""
    layers = _linear_keys(states[0])
    weights = [torch.stack([s[f"{k}.weight"].t() for s in states]).to(device).contiguous() for k in layers]
    biases = [torch.stack([s[f"{k}.bias"][None] for s in states]).to(device) for k in layers]
    return StackedMLP(
        [w.requires_grad_(requires_grad) for w in weights], [b.requires_grad_(requires_grad) for b in biases]
    )


def _stack_critic(
    states: list[dict[str, torch.Tensor]], device: torch.device, requires_grad: bool = False
) -> StackedMLP:
    """EnsembleLinear weights are [2, in, out] per client: stacked as [2C, in, out]."""
    layers = _linear_keys(states[0])
    weights = [torch.cat([s[f"{k}.weight"] for s in states]).to(device).contiguous() for k in layers]
    biases = [torch.cat([s[f"{k}.bias"] for s in states]).to(device).contiguous() for k in layers]
    return StackedMLP(
        [w.requires_grad_(requires_grad) for w in weights], [b.requires_grad_(requires_grad) for b in biases]
    )


def _actor_state(actor: StackedMLP, client: int) -> dict[str, torch.Tensor]:
    state = {}
    for index, (weight, bias) in enumerate(zip(actor.weights, actor.biases)):
        state[f"net.{2 * index}.weight"] = weight[client].detach().t().cpu().contiguous()
        state[f"net.{2 * index}.bias"] = bias[client, 0].detach().cpu().clone()
    return state


def _critic_state(critic: StackedMLP, client: int) -> dict[str, torch.Tensor]:
    state = {}
    for index, (weight, bias) in enumerate(zip(critic.weights, critic.biases)):
        state[f"layers.{index}.weight"] = weight[2 * client : 2 * client + 2].detach().cpu().clone()
        state[f"layers.{index}.bias"] = bias[2 * client : 2 * client + 2].detach().cpu().clone()
    return state


def _pack_actor(actor: StackedMLP, client: int) -> np.ndarray:
    """The same vector as :func:`common.algorithm.packing.pack` of client ``client``'s Actor."""
    return np.concatenate([t.reshape(-1).numpy() for t in _actor_state(actor, client).values()])


def _pack_critic(critic: StackedMLP, client: int) -> np.ndarray:
    return np.concatenate([t.reshape(-1).numpy() for t in _critic_state(critic, client).values()])


@torch.no_grad()
def _fill_actor(actor: StackedMLP, vectors: np.ndarray, device: torch.device) -> None:
    """Every client's copy set from packed actor vectors: one pi_fed [n] for all, or one per client [C, n]."""
    source, offset = _member_rows(vectors, device), 0
    members = source.shape[0]
    for weight, bias in zip(actor.weights, actor.biases):
        count = weight.shape[1] * weight.shape[2]  # nn.Linear's [out, in], stacked transposed as [in, out]
        weight.copy_(source[:, offset : offset + count].view(members, weight.shape[2], weight.shape[1]).transpose(1, 2))
        offset += count
        bias.copy_(source[:, offset : offset + bias.shape[2]].view(members, 1, -1))
        offset += bias.shape[2]


@torch.no_grad()
def _fill_critic(critic: StackedMLP, vectors: np.ndarray, device: torch.device) -> None:
    """The same for twin critics: client c's two heads are rows 2c and 2c+1 of the member axis."""
    source, offset = _member_rows(vectors, device), 0
    members = source.shape[0]
    for weight, bias in zip(critic.weights, critic.biases):
        clients, (inputs, outputs) = weight.shape[0] // 2, weight.shape[1:]
        count = 2 * inputs * outputs
        weight.view(clients, 2, inputs, outputs).copy_(
            source[:, offset : offset + count].view(members, 2, inputs, outputs)
        )
        offset += count
        bias.view(clients, 2, 1, outputs).copy_(source[:, offset : offset + 2 * outputs].view(members, 2, 1, outputs))
        offset += 2 * outputs


def _member_rows(vectors: np.ndarray, device: torch.device) -> torch.Tensor:
    """[n] or [C, n] packed vectors as a [1 or C, n] tensor (one row broadcasts to every client)."""
    source = torch.as_tensor(vectors, device=device)
    return source[None] if source.dim() == 1 else source


def _stack_adam(net: StackedMLP, states: list[dict[str, Any]], lr: float, rows: int) -> StackedAdam:
    """Adam state dicts in torch.optim.Adam's layout (one per client, possibly never stepped) as one StackedAdam;
    ``rows`` is how many members of the stack each client owns (actor 1, twin critic 2)."""
    parameters = net.parameters()
    moments = []
    for index, parameter in enumerate(parameters):
        firsts, seconds = [], []
        for client, state in enumerate(states):
            saved = state["state"].get(index)
            shape = parameter[rows * client : rows * client + rows].shape
            if saved is None:
                firsts.append(torch.zeros(shape))
                seconds.append(torch.zeros(shape))
            else:
                first, second = saved["exp_avg"], saved["exp_avg_sq"]
                if rows == 1:  # the actor: nn.Linear's [out, in] weights and [out] biases, stacked as [1, in, out]
                    first, second = (
                        (first.t()[None], second.t()[None])
                        if index % 2 == 0
                        else (first[None, None], second[None, None])
                    )
                firsts.append(first)
                seconds.append(second)
        moments.append(
            (torch.cat(firsts).to(parameter.device).contiguous(), torch.cat(seconds).to(parameter.device).contiguous())
        )
    device = parameters[0].device
    steps = [
        torch.tensor(float(state["state"][0]["step"]) if 0 in state["state"] else 0.0, device=device)
        for state in states
        for _ in range(rows)
    ]
    return StackedAdam(parameters, lr, steps, moments)


def _adam_state(optimizer: StackedAdam, client: int, rows: int, groups: list[dict[str, Any]]) -> dict[str, Any]:
    """Client ``client``'s part as an Adam state dict (torch.optim.Adam's layout) that LocalLearner can load."""
    step = float(optimizer.steps[rows * client])
    state: dict[int, dict[str, torch.Tensor]] = {}
    if step > 0:
        for index, (first, second) in enumerate(optimizer.moments):
            if rows == 1:  # the actor: back to nn.Linear's [out, in] weights and [out] biases
                first_c, second_c = (
                    (first[client].t(), second[client].t()) if index % 2 == 0 else (first[client, 0], second[client, 0])
                )
            else:
                first_c, second_c = (
                    first[rows * client : rows * client + rows],
                    second[rows * client : rows * client + rows],
                )
            state[index] = {
                "step": torch.tensor(step),  # contiguous: the fused Adam kernel reads raw memory
                "exp_avg": first_c.detach().cpu().contiguous().clone(),
                "exp_avg_sq": second_c.detach().cpu().contiguous().clone(),
            }
    return {"state": state, "param_groups": [dict(group) for group in groups]}
