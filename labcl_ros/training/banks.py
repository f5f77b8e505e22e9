"""The memory banks M_J (junction representations) and M_B (hard negatives) of the id space."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


class MemoryBank:
    """First in, first out ring of `size` detached, L2-normalised vectors; only filled entries count."""

    def __init__(self, size: int, dim: int, device: torch.device | str = "cpu") -> None:
        self.size = size
        self.buffer = torch.zeros(size, dim, device=device)
        self.pointer = 0  # next slot to write
        self.count = 0  # filled entries

    def __len__(self) -> int:
        return self.count

    def entries(self) -> torch.Tensor:
        """(count, dim), oldest first."""
        if self.count < self.size:
            return self.buffer[: self.count]
        return torch.cat([self.buffer[self.pointer:], self.buffer[: self.pointer]])

    @torch.no_grad()
    def push(self, vectors: torch.Tensor) -> None:
        if self.size == 0 or len(vectors) == 0:
            return
        vectors = F.normalize(vectors.detach().float(), dim=1)[-self.size:]
        n = len(vectors)
        index = (self.pointer + torch.arange(n, device=self.buffer.device)) % self.size
        self.buffer[index] = vectors.to(self.buffer.device)
        self.pointer = (self.pointer + n) % self.size
        self.count = min(self.size, self.count + n)

    def state_dict(self) -> dict:
        return {"buffer": self.buffer.detach().cpu().clone(), "pointer": self.pointer, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        if tuple(state["buffer"].shape) != tuple(self.buffer.shape):
            shape = tuple(state["buffer"].shape)
            raise ValueError(f"memory bank of shape {shape}, expected {tuple(self.buffer.shape)}")
        self.buffer.copy_(state["buffer"])
        self.pointer = int(state["pointer"])
        self.count = int(state["count"])


def hard_negatives(z: torch.Tensor, junction_prob: torch.Tensor, is_background: torch.Tensor,
                   fraction: float) -> torch.Tensor:
    """The `fraction` (rounded up) of background cells with the highest predicted junction
    probability, i.e. the largest prediction errors; z (N, D), probability and mask (N,)."""
    background = torch.nonzero(is_background).flatten()
    count = math.ceil(fraction * len(background))
    if count == 0:
        return z[:0]
    top = torch.topk(junction_prob[background], count, sorted=True).indices
    return z[background[top]]
