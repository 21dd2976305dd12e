"""Adam for the single learner: torch's fused kernel, without torch.optim.

``torch.optim.Optimizer`` imports ``torch._dynamo`` the first time one is built (its methods are wrapped in
``torch._disable_dynamo``): 0.85 CPU-s here, paid by every ``flwr-clientapp`` process, since the deployment
runtime starts one per message. This class calls the same fused kernel that ``torch.optim.Adam(fused=True)``
calls, so its updates are bitwise the same, and reads and writes the same state dict, so saved client
states and the batched learner's conversion are unchanged.
"""

from __future__ import annotations

from typing import Any, cast

import torch

BETAS = (0.9, 0.999)  # torch.optim.Adam's defaults, as the authors' TD3-BC uses them
EPSILON = 1e-8


class FusedAdam:
    """Adam over ``parameters`` (no weight decay, no amsgrad), one fused kernel call per step."""

    def __init__(self, parameters: list[torch.nn.Parameter], lr: float) -> None:
        self.parameters: list[torch.Tensor] = list(parameters)
        self.lr = lr
        self.first: list[torch.Tensor] = []
        self.second: list[torch.Tensor] = []
        self.steps: list[torch.Tensor] = []

    def zero_grad(self) -> None:
        for parameter in self.parameters:
            parameter.grad = None

    @torch.no_grad()
    def step(self) -> None:
        if not self.steps:  # lazily, as torch does: a never-stepped optimizer has an empty state
            self.first = [torch.zeros_like(p) for p in self.parameters]
            self.second = [torch.zeros_like(p) for p in self.parameters]
            self.steps = [torch.zeros((), dtype=torch.float32, device=p.device) for p in self.parameters]
        torch._foreach_add_(self.steps, 1)
        grads = cast(list[torch.Tensor], [p.grad for p in self.parameters])  # backward gave each one a grad
        torch._fused_adam_(
            self.parameters,
            grads,
            self.first,
            self.second,
            [],
            self.steps,
            amsgrad=False,
            lr=self.lr,
            beta1=BETAS[0],
            beta2=BETAS[1],
            weight_decay=0.0,
            eps=EPSILON,
            maximize=False,
        )

    def state_dict(self) -> dict[str, Any]:
        """``torch.optim.Adam(fused=True).state_dict()``'s layout."""
        state = {
            index: {"step": step.clone(), "exp_avg": first.clone(), "exp_avg_sq": second.clone()}
            for index, (step, first, second) in enumerate(zip(self.steps, self.first, self.second))
        }
        group = {
            "lr": self.lr,
            "betas": BETAS,
            "eps": EPSILON,
            "weight_decay": 0.0,
            "amsgrad": False,
            "maximize": False,
            "foreach": None,
            "capturable": False,
            "differentiable": False,
            "fused": True,
            "decoupled_weight_decay": False,
            "params": list(range(len(self.parameters))),
        }
        return {"state": state, "param_groups": [group]}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        count = len(self.parameters)
        state = saved["state"]
        if not state:
            self.first, self.second, self.steps = [], [], []
            return
        if sorted(state) != list(range(count)):
            raise ValueError(f"Adam state for parameters {sorted(state)}; this model has {count}")
        for index, parameter in enumerate(self.parameters):
            if state[index]["exp_avg"].shape != parameter.shape:
                raise ValueError(
                    f"Adam state of parameter {index} has shape {tuple(state[index]['exp_avg'].shape)};"
                    f" the parameter has {tuple(parameter.shape)}"
                )
        # copied into the parameters' own layout: the fused kernel reads raw memory
        self.first = [torch.empty_like(p).copy_(state[i]["exp_avg"]) for i, p in enumerate(self.parameters)]
        self.second = [torch.empty_like(p).copy_(state[i]["exp_avg_sq"]) for i, p in enumerate(self.parameters)]
        self.steps = [
            torch.zeros((), dtype=torch.float32, device=p.device).copy_(torch.as_tensor(state[i]["step"]))
            for i, p in enumerate(self.parameters)
        ]
        self.lr = float(saved["param_groups"][0]["lr"])
