"""Training-step throughput: the fast path (`amp`: bf16 autocast of the network on channels-last
activations, the contrastive denominator's hand-written backward pass with bf16 inputs, the
allocator keeping freed memory, the colour jitter as one matrix and fused Adam, as labcl_train
runs it) against today's fp32 step (plain autograd of the same loss, `reference_losses`; the float
colour jitter, `reference_augment`; Adam tensor by tensor), and their loss curves.

Both paths run the trainer's own step (a batch from the trainer's data loader, the network, the
full LaB-CL objective, backward, Adam) from the same initial weights on the same batches,
alternately, so a machine that is busy with other work slows both alike and the ratio stays
meaningful, and the two loss curves can be compared step by step.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from labcl_ros.data.synth.generate import generate_dataset
from labcl_ros.harness.reference_augment import photometric_reference
from labcl_ros.harness.reference_losses import balanced_contrastive_reference
from labcl_ros.training.allocator import keep_freed_memory
from labcl_ros.training.config import TrainConfig
from labcl_ros.training.trainer import Trainer


@dataclasses.dataclass
class StepTiming:
    reference_s: list[float]  # fp32 steps
    fast_s: list[float]  # fast-path steps
    reference_loss: list[float]  # total loss of every step, warm-up included
    fast_loss: list[float]
    batch_size: int
    views: int
    fast_bf16: bool  # whether the fast path's network ran under bf16 (not on a CPU without native bf16)

    def summary(self) -> dict[str, float | int | list[float]]:
        reference, fast = float(np.median(self.reference_s)), float(np.median(self.fast_s))
        ref_loss, fast_loss = np.array(self.reference_loss), np.array(self.fast_loss)
        return {
            "batch_size": self.batch_size,
            "views": self.views,
            "fast_bf16": self.fast_bf16,
            "reference_step_ms": reference * 1e3,
            "fast_step_ms": fast * 1e3,
            "reference_images_per_s": self.batch_size / reference,
            "images_per_s": self.batch_size / fast,
            "speedup": reference / fast,
            "steps": len(ref_loss),
            "loss_first": [float(ref_loss[0]), float(fast_loss[0])],
            "loss_last": [float(ref_loss[-1]), float(fast_loss[-1])],
            # Mean of |fast - fp32| / fp32 over the steps: how closely the two curves agree.
            "loss_mean_relative_difference": float(np.mean(np.abs(fast_loss - ref_loss) / np.abs(ref_loss))),
            "reference_loss": ref_loss.round(5).tolist(),
            "fast_loss": fast_loss.round(5).tolist(),
        }


def _trainer(config: TrainConfig, data: Path, out: Path, fast: bool) -> Trainer:
    """The fast path is the config's own (with amp on); the reference is today's step: fp32, the
    autograd loss, the float colour jitter, Adam's per-tensor update, augmentation in the training
    process."""
    changes = {"amp": True} if fast else {"amp": False, "workers": 0}
    config = dataclasses.replace(config, data=[], steps_per_epoch=None, max_images=None, max_val_images=1,
                                 device="cpu", **changes)
    trainer = Trainer(config, data, out, progress=False, log=lambda _: None)
    if not fast:
        trainer.objective.contrastive_loss = balanced_contrastive_reference
        trainer.dataset.colour = photometric_reference
        trainer.optimizer = torch.optim.Adam(trainer.model.parameters(), lr=config.lr)  # the per-tensor update
    return trainer


def _batches(trainer: Trainer):
    """The trainer's own loader, epoch after epoch, forever."""
    epoch = 0
    while True:
        trainer.sampler.set_epoch(epoch)
        yield from DataLoader(trainer.dataset, batch_size=trainer.config.batch_size, sampler=trainer.sampler,
                              num_workers=trainer.config.workers)
        epoch += 1


def time_training_steps(config: TrainConfig, steps: int = 20, warmup: int = 3) -> StepTiming:
    """Step times and losses of both paths on synthetic scenes (generated in a temp dir), enough
    for one epoch of all the steps, so a loader's worker starts once, in the warm-up."""
    with tempfile.TemporaryDirectory(prefix="labcl_bench_train_") as tmp:
        data = Path(tmp) / "data"
        # A tenth is held out for validation; one spare batch keeps the epoch from ending early.
        images = math.ceil(config.batch_size * (warmup + steps + 1) / 0.9) + 1
        generate_dataset(data, images, seed=11, test_fraction=0.0, progress=False)
        reference = _trainer(config, data, Path(tmp) / "fp32", fast=False)
        fast = _trainer(config, data, Path(tmp) / "fast", fast=True)
        feeds = {id(reference): _batches(reference), id(fast): _batches(fast)}
        times: dict[int, list[float]] = {id(reference): [], id(fast): []}
        losses: dict[int, list[float]] = {id(reference): [], id(fast): []}
        for step in range(warmup + steps):
            for trainer in (reference, fast):
                # labcl_train keeps freed memory for the next step; today's step ran without that.
                keep_freed_memory(trainer is fast)
                start = time.perf_counter()
                _, loss = trainer._train_step(next(feeds[id(trainer)]), 0)
                trainer.step += 1
                if step >= warmup:
                    times[id(trainer)].append(time.perf_counter() - start)
                losses[id(trainer)].append(loss)
    keep_freed_memory(False)
    return StepTiming(times[id(reference)], times[id(fast)], losses[id(reference)], losses[id(fast)],
                      config.batch_size, reference.objective.views, fast.bf16)
