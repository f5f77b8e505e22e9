"""What the machine allows: its measured matrix-multiply rate and peak memory (its CPU features
are in `labcl_ros.cpu_features`, which the trainer reads too)."""

from __future__ import annotations

import resource
import statistics
import sys
import time
from dataclasses import dataclass

import torch


@dataclass
class MatmulRate:
    """FLOP/s of a large square torch.mm: the median run, and the fastest (closest to a quiet machine)."""

    median: float
    best: float


def matmul_rate(size: int = 2048, repeats: int = 10, dtype: torch.dtype = torch.float32,
                device: torch.device | None = None) -> MatmulRate:
    """The rate of a large square torch.mm at torch's current thread count: the ceiling a
    convolution network's forward pass is compared against."""
    device = device or torch.device("cpu")
    a = torch.randn(size, size, device=device).to(dtype)
    b = torch.randn(size, size, device=device).to(dtype)
    out = torch.empty(size, size, device=device, dtype=dtype)
    times = []
    with torch.inference_mode():
        torch.mm(a, b, out=out)  # warm-up: thread pool and packing buffers
        for _ in range(repeats):
            _synchronize(device)
            start = time.perf_counter()
            torch.mm(a, b, out=out)
            _synchronize(device)
            times.append(time.perf_counter() - start)
    flops = 2.0 * size**3
    return MatmulRate(median=flops / statistics.median(times), best=flops / min(times))


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_resident_mb() -> float:
    """Peak resident set size of this process so far (ru_maxrss: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0
