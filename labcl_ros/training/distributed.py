"""torchrun / DistributedDataParallel plumbing: process group set-up and gathers.

The contrastive losses are computed on every rank over the features of all ranks; the local
slice of a gather keeps its autograd graph, so each rank's backward reaches exactly its own
part and the DDP all-reduce sums the parts into the gradient of the global loss.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def context_from_environment() -> DistContext:
    """Rank and world size as torchrun sets them; a single process otherwise."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    return DistContext(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))


def init_process_group(context: DistContext, device: torch.device, init_method: str | None = None) -> None:
    if not context.enabled or dist.is_initialized():
        return
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, init_method=init_method or "env://", rank=context.rank,
                            world_size=context.world_size)


def gather_with_grad(tensor: torch.Tensor, context: DistContext) -> torch.Tensor:
    """Concatenate every rank's `tensor` along dim 0 (rank order; sizes may differ); only the
    local slice carries gradient."""
    if not context.enabled:
        return tensor
    size = torch.tensor([tensor.shape[0]], device=tensor.device)
    sizes = [torch.zeros_like(size) for _ in range(context.world_size)]
    dist.all_gather(sizes, size)
    sizes = [int(s.item()) for s in sizes]
    longest = max(sizes)
    padded = tensor.detach().new_zeros((longest, *tensor.shape[1:]))
    padded[: tensor.shape[0]] = tensor.detach()
    parts = [torch.empty_like(padded) for _ in range(context.world_size)]
    dist.all_gather(parts, padded.contiguous())
    parts = [part[:n] for part, n in zip(parts, sizes)]
    parts[context.rank] = tensor
    return torch.cat(parts)


def any_rank(flag: bool, context: DistContext, device: torch.device) -> bool:
    """True on every rank when `flag` is set on any (used to stop all ranks together)."""
    if not context.enabled:
        return flag
    value = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0)


def barrier(context: DistContext) -> None:
    if context.enabled:
        dist.barrier()
