"""Training-step throughput: the fast path (bf16 autocast of the network) against the fp32 step.

Both paths run the trainer's own step (a batch from the trainer's data loader, the network, the
full LaB-CL objective, backward, Adam) on the same synthetic scenes, alternately, so a machine
that is busy with other work slows both alike and the ratio stays meaningful.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from labcl_ros.data.synth.generate import generate_dataset
from labcl_ros.training.config import TrainConfig
from labcl_ros.training.trainer import Trainer


@dataclasses.dataclass
class StepTiming:
    reference_s: list[float]  # fp32 steps
    fast_s: list[float]  # bf16 autocast steps
    batch_size: int
    views: int

    def summary(self) -> dict[str, float]:
        reference, fast = float(np.median(self.reference_s)), float(np.median(self.fast_s))
        return {
            "batch_size": self.batch_size,
            "views": self.views,
            "reference_step_ms": reference * 1e3,
            "fast_step_ms": fast * 1e3,
            "reference_images_per_s": self.batch_size / reference,
            "images_per_s": self.batch_size / fast,
            "speedup": reference / fast,
        }


def _trainer(config: TrainConfig, data: Path, out: Path, amp: bool) -> Trainer:
    config = dataclasses.replace(config, amp=amp, data=[], steps_per_epoch=None, max_val_images=1, device="cpu")
    return Trainer(config, data, out, progress=False, log=lambda _: None)


def _batches(trainer: Trainer):
    """The trainer's own loader, epoch after epoch, forever."""
    epoch = 0
    while True:
        trainer.sampler.set_epoch(epoch)
        yield from DataLoader(trainer.dataset, batch_size=trainer.config.batch_size, sampler=trainer.sampler,
                              num_workers=0)
        epoch += 1


def time_training_steps(config: TrainConfig, steps: int = 20, warmup: int = 3, images: int = 32) -> StepTiming:
    """Median-ready step times of both paths on `images` synthetic scenes (generated in a temp dir)."""
    with tempfile.TemporaryDirectory(prefix="labcl_bench_train_") as tmp:
        data = Path(tmp) / "data"
        generate_dataset(data, images + 2, seed=11, test_fraction=0.0, progress=False)
        reference = _trainer(config, data, Path(tmp) / "fp32", amp=False)
        fast = _trainer(config, data, Path(tmp) / "bf16", amp=True)
        feeds = {id(reference): _batches(reference), id(fast): _batches(fast)}
        times: dict[int, list[float]] = {id(reference): [], id(fast): []}
        for step in range(warmup + steps):
            for trainer in (reference, fast):
                start = time.perf_counter()
                trainer._train_step(next(feeds[id(trainer)]), 0)
                if step >= warmup:
                    times[id(trainer)].append(time.perf_counter() - start)
    return StepTiming(times[id(reference)], times[id(fast)], config.batch_size, reference.objective.views)


def bf16_available() -> bool:
    """Whether this CPU runs bfloat16 matmuls natively (AMX or AVX-512 BF16), as oneDNN reports it."""
    return bool(getattr(torch.backends.mkldnn, "is_available", lambda: False)()) and \
        torch.ops.mkldnn._is_mkldnn_bf16_supported()
