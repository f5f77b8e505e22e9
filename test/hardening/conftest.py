"""Fixtures of the hardening tests: the colcon-installed node as `ros2 run` starts it, and a
checkpoint slow enough that frames arrive faster than it detects."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from labcl_ros.model.checkpoint import save_checkpoint
from labcl_ros.model.network import LaBCLNet, ModelConfig
from labcl_ros.tools.stress import RunOptions


@pytest.fixture(scope="session")
def node_command(colcon_install: Path, ros2_run_command: Callable[..., list[str]]) -> list[str]:
    """`ros2 run labcl_ros labcl_node`, resolved in the colcon install."""
    return ros2_run_command(colcon_install, "labcl_node")


@pytest.fixture(scope="session")
def slow_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A light network at 512 px input: about a tenth of a second per frame on one core, so a
    100 Hz stream overloads it and a signal arrives while it is inside a forward pass."""
    torch.manual_seed(0)
    config = ModelConfig(backbone="light", input_size=512, output_stride=32, feature_channels=64,
                         projector_hidden=32, projector_out=16, prototype_hidden=32)
    path = tmp_path_factory.mktemp("slow_checkpoint") / "slow.pt"
    return save_checkpoint(path, LaBCLNet(config).eval())


@pytest.fixture(scope="module")
def module_options(node_command: list[str], installed_env: dict[str, str], tiny_checkpoint: Path,
                   tmp_path_factory: pytest.TempPathFactory) -> RunOptions:
    """The installed node with the tiny model on 128 px frames."""
    return RunOptions(command=node_command, model=str(tiny_checkpoint), size=128, warmup_s=0.5,
                      log_dir=tmp_path_factory.mktemp("node_logs"), startup_timeout=90.0, env=installed_env)


@pytest.fixture
def run_options(module_options: RunOptions, tmp_path: Path) -> RunOptions:
    """A copy of `module_options` for one test, logs kept in its tmp_path."""
    return dataclasses.replace(module_options, log_dir=tmp_path / "logs")
