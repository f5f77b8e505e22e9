"""An exponential moving average of the weights (Polyak averaging), for validation and shipping.

At a constant learning rate the weights wander around a plateau from step to step; their average
over the last few hundred steps sits nearer its middle. The average covers every floating-point
tensor of the state dict (parameters and batch-norm statistics, so that the two match each other);
integer buffers (batch counts) are copied. It starts from the weights training starts from, so a
fine-tuning run averages from its starting model, and it costs one fused lerp per step.
"""

from __future__ import annotations

import copy
from typing import Any

import torch


class WeightAverage:
    """`model`'s weights averaged over steps with weight `1 - decay` for the newest."""

    def __init__(self, model: torch.nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        averaged, current = self.model.state_dict(), model.state_dict()
        floats = [name for name, tensor in averaged.items() if tensor.is_floating_point()]
        torch._foreach_lerp_([averaged[name] for name in floats], [current[name] for name in floats], 1.0 - self.decay)
        for name, tensor in averaged.items():
            if not tensor.is_floating_point():
                tensor.copy_(current[name])
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"weights": {k: v.detach().cpu().clone() for k, v in self.model.state_dict().items()},
                "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["weights"])
        self.updates = int(state["updates"])
