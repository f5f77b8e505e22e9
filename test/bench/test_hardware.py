"""Machine figures: matmul rate, CPU features, peak memory (structure only, never speed)."""

from __future__ import annotations

import subprocess
import sys

import torch

from labcl_ros.bench.hardware import cpu_flags, cpu_supports_bf16, matmul_rate


def test_matmul_rate_reports_median_and_best():
    rate = matmul_rate(size=128, repeats=5)
    assert 0 < rate.median <= rate.best


def test_bf16_support_follows_the_cpu_flags():
    assert cpu_supports_bf16() == bool(cpu_flags() & {"avx512_bf16", "amx_bf16"})
    assert matmul_rate(size=64, repeats=2, dtype=torch.bfloat16).best > 0


def test_peak_resident_memory_sees_an_allocation():
    """In a fresh process, whose peak is not already above the allocation."""
    script = (
        "import numpy as np\n"
        "from labcl_ros.bench.hardware import peak_resident_mb\n"
        "before = peak_resident_mb()\n"
        "block = np.ones(256 * 1024 * 1024, dtype=np.uint8)\n"
        "print(before, peak_resident_mb())\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    before, after = map(float, result.stdout.split())
    assert before > 0 and after - before >= 200  # of the 256 MiB
