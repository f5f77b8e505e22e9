"""The training process keeps freed memory: a large block freed and allocated again reuses its
pages instead of faulting in fresh ones (counted as minor page faults, not timed)."""

from __future__ import annotations

import platform
import resource

import numpy as np
import pytest

from labcl_ros.training.allocator import keep_freed_memory

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="mallopt is glibc's")


def _faults_of_two_large_blocks() -> int:
    """Minor page faults of allocating, touching and freeing an 80 MB block twice, after once."""
    def touch() -> None:
        block = np.ones(10_000_000)  # 80 MB, above glibc's largest mmap threshold
        del block

    touch()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    touch()
    touch()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_freed_blocks_are_reused_without_new_page_faults() -> None:
    try:
        assert keep_freed_memory(False)
        fresh = _faults_of_two_large_blocks()
        assert keep_freed_memory(True)
        kept = _faults_of_two_large_blocks()
    finally:
        keep_freed_memory(False)  # the rest of the suite runs with glibc's defaults
    assert fresh > 100  # each block is mapped afresh and faulted in
    assert kept < fresh / 10
