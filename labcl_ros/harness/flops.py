"""Parameters and multiply-accumulates of a network, counted with forward hooks.

Only convolutions and linear layers are counted for MACs (batch norm, activations and pooling
are a rounding error next to them in a ResNet); FLOPs = 2 x MACs (a multiply and an add).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class Cost:
    macs: int  # per image
    parameters: int  # of the layers that ran

    @property
    def flops(self) -> int:
        return 2 * self.macs


def layer_macs(module: nn.Module, output: torch.Tensor) -> int:
    """MACs of one Conv2d or Linear call, for the whole batch in `output`."""
    if isinstance(module, nn.Conv2d):
        kernel = module.kernel_size[0] * module.kernel_size[1]
        return output.numel() * (module.in_channels // module.groups) * kernel
    if isinstance(module, nn.Linear):
        return output.numel() * module.in_features
    raise TypeError(f"no MAC count for {type(module).__name__}")


def count_cost(network: nn.Module, example: torch.Tensor) -> Cost:
    """Run `network` once on `example` (any batch size) and count what ran, so parts that
    inference skips (LaB-CL's projectors and prototype makers) are left out."""
    macs = 0
    ran: dict[int, nn.Module] = {}

    def hook(module: nn.Module, _inputs: tuple, output: torch.Tensor) -> None:
        nonlocal macs
        if isinstance(module, (nn.Conv2d, nn.Linear)):
            macs += layer_macs(module, output)
        ran[id(module)] = module

    owners = [m for m in network.modules() if any(True for _ in m.parameters(recurse=False))]
    handles = [m.register_forward_hook(hook) for m in owners]
    try:
        with torch.inference_mode():
            network(example)
    finally:
        for handle in handles:
            handle.remove()
    parameters = sum(p.numel() for m in ran.values() for p in m.parameters(recurse=False))
    return Cost(macs=macs // len(example), parameters=parameters)
