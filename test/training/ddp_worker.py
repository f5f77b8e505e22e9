"""Run by torchrun from test_distributed.py (two CPU processes, gloo); not a test module itself.

  ddp_worker.py gradient OUT        gathered contrastive loss: per-rank gradients vs one process
  ddp_worker.py train DATA OUT      a tiny DDP training; each rank dumps its weights and banks
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
import torch.distributed as dist
import torch.nn.functional as F

from labcl_ros.model.network import ModelConfig
from labcl_ros.training.config import LossConfig, TrainConfig
from labcl_ros.training.distributed import context_from_environment, gather_with_grad, init_process_group
from labcl_ros.training.losses import balanced_contrastive
from labcl_ros.training.trainer import Trainer

torch.set_num_threads(1)


def gradient(out: Path) -> None:
    context = context_from_environment()
    init_process_group(context, torch.device("cpu"))
    generator = torch.Generator().manual_seed(0)
    everything = F.normalize(torch.randn(10, 6, generator=generator), dim=1)
    labels = torch.tensor([0, 1, 0, 0, 1, 0, 0, 0, 1, 0])
    prototypes = F.normalize(torch.randn(2, 6, generator=generator), dim=1)
    # Uneven shares (4 and 6 rows) exercise the padded gather.
    share = slice(0, 4) if context.rank == 0 else slice(4, 10)
    local = everything[share].clone().requires_grad_()
    gathered = gather_with_grad(local, context)
    all_labels = gather_with_grad(labels[share], context)
    cl, pull = balanced_contrastive(gathered, all_labels, prototypes, temperature=0.1, attraction=True)
    ((cl + 10 * pull) * context.world_size).backward()
    # Each rank's backward reaches its own rows only; scaled by the world size, DDP's average of
    # such per-rank gradients is the gradient of the global loss.
    grad = local.grad / context.world_size
    parts = [torch.zeros(6, 6) for _ in range(2)]
    padded = torch.zeros(6, 6)
    padded[: len(grad)] = grad
    dist.all_gather(parts, padded)
    if context.rank == 0:
        reference = everything.clone().requires_grad_()
        cl_ref, pull_ref = balanced_contrastive(reference, labels, prototypes, temperature=0.1, attraction=True)
        (cl_ref + 10 * pull_ref).backward()
        mine = torch.cat([parts[0][:4], parts[1][:6]])
        out.write_text(json.dumps({"max_error": float((reference.grad - mine).abs().max()),
                                   "loss_error": float(abs(cl - cl_ref))}))
    dist.destroy_process_group()


def train(data: Path, out: Path) -> None:
    context = context_from_environment()
    config = TrainConfig(
        model=ModelConfig(backbone="light", input_size=64, output_stride=16, feature_channels=16,
                          projector_hidden=32, projector_out=16, prototype_hidden=32),
        loss=LossConfig(bank_size=16), epochs=2, batch_size=1, device="cpu", seed=5, max_val_images=2,
    )
    trainer = Trainer(config, data, out, context=context, progress=False, log=lambda _: None)
    trainer.fit()
    torch.save({"state": trainer.model.state_dict(), "banks": trainer.objective.state_dict(),
                "steps": trainer.global_step}, out / f"rank{context.rank}.pt")
    dist.destroy_process_group()


if __name__ == "__main__":
    if sys.argv[1] == "gradient":
        gradient(Path(sys.argv[2]))
    else:
        train(Path(sys.argv[2]), Path(sys.argv[3]))
