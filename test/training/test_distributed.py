"""Two processes on the CPU with the gloo backend, started by torchrun as a user would."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

WORKER = Path(__file__).with_name("ddp_worker.py")
REPO_ROOT = Path(__file__).resolve().parents[2]


def torchrun(*args: str) -> None:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
               str(WORKER), *args]
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]


def test_gathered_contrastive_gradient_equals_the_single_process_gradient(tmp_path) -> None:
    out = tmp_path / "gradient.json"
    torchrun("gradient", str(out))
    result = json.loads(out.read_text())
    assert result["loss_error"] < 1e-6
    assert result["max_error"] < 1e-6


def test_two_process_training_keeps_ranks_identical(synthetic_data, tmp_path) -> None:
    torchrun("train", str(synthetic_data), str(tmp_path))
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]
    # 5 training images over 2 ranks: DistributedSampler pads to 3 each, batch 1, 2 epochs.
    assert ranks[0]["steps"] == ranks[1]["steps"] == 6
    # Weights stay identical; BatchNorm running statistics are per rank between DDP's broadcasts
    # of rank 0's buffers, and rank 0's are the ones saved.
    for name, value in ranks[0]["state"].items():
        if "running_" not in name and "num_batches" not in name:
            assert torch.equal(value, ranks[1]["state"][name]), name
    for bank in ("junction", "hard"):
        assert torch.equal(ranks[0]["banks"][bank]["buffer"], ranks[1]["banks"][bank]["buffer"])
        assert ranks[0]["banks"][bank]["count"] == ranks[1]["banks"][bank]["count"] > 0
    assert (tmp_path / "last.pt").is_file() and (tmp_path / "log.csv").is_file()
