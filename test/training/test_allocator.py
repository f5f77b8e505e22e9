"""The training process keeps freed memory: a large block freed and allocated again reuses its
pages instead of faulting in fresh ones (counted as minor page faults, not timed)."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

pytestmark = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="mallopt is glibc's")

# Measured in a fresh interpreter: in the test process, a large free chunk that earlier tests left
# in the heap can serve the block without any new mapping, and the default case then shows no
# faults either (seen once in `make test`).
_MEASURE = """
import json, resource
import numpy as np
from labcl_ros.training.allocator import keep_freed_memory

def faults_of_two_large_blocks():
    def touch():
        block = np.ones(10_000_000)  # 80 MB, above glibc's largest mmap threshold
        del block
    touch()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    touch()
    touch()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

took = [keep_freed_memory(False)]
fresh = faults_of_two_large_blocks()
took.append(keep_freed_memory(True))
kept = faults_of_two_large_blocks()
print(json.dumps({"took": took, "fresh": fresh, "kept": kept}))
"""


def test_freed_blocks_are_reused_without_new_page_faults() -> None:
    """Minor page faults of allocating, touching and freeing an 80 MB block twice (after once),
    with glibc's defaults and then with freed memory kept."""
    done = subprocess.run([sys.executable, "-c", _MEASURE], capture_output=True, text=True, timeout=120, check=True)
    measured = json.loads(done.stdout)
    assert measured["took"] == [True, True]
    assert measured["fresh"] > 100  # each block is mapped afresh and faulted in
    assert measured["kept"] < measured["fresh"] / 10
