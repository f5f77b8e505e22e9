"""What the machine allows: its measured matrix-multiply rate, CPU features, peak memory."""

from __future__ import annotations

import platform
import resource
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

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


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def cpu_supports_bf16() -> bool:
    """Native bf16 arithmetic (AVX512-BF16 or AMX); without it autocast bf16 is emulated and slow."""
    return bool(cpu_flags() & {"avx512_bf16", "amx_bf16"})


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def peak_resident_mb() -> float:
    """Peak resident set size of this process so far (ru_maxrss: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024.0 * 1024.0) if sys.platform == "darwin" else peak / 1024.0
