"""Machine figures: matmul rate, CPU features, peak memory (structure only, never speed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from labcl_ros.cpu_features import cpu_flags, cpu_supports_bf16
from labcl_ros.harness.hardware import matmul_rate, peak_resident_mb


def test_matmul_rate_reports_median_and_best():
    rate = matmul_rate(size=128, repeats=5)
    assert 0 < rate.median <= rate.best


def test_bf16_support_follows_the_cpu_flags():
    assert cpu_supports_bf16() == bool(cpu_flags() & {"avx512_bf16", "amx_bf16"})
    assert matmul_rate(size=64, repeats=2, dtype=torch.bfloat16).best > 0


def _status_mib(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024.0  # the kernel writes kB
    raise AssertionError(f"no {field} in /proc/self/status")


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="needs Linux /proc")
def test_peak_resident_memory_lies_between_the_resident_and_the_virtual_peak():
    """At least what is resident now, at most the largest address space so far (a unit slip
    of 1024 either way fails one side)."""
    block = np.ones(64 * 1024 * 1024, dtype=np.uint8)  # 64 MiB, touched
    peak = peak_resident_mb()
    assert block[-1] == 1
    assert _status_mib("VmRSS") * 0.99 <= peak <= _status_mib("VmPeak")
