"""Fixtures of the hardening tests: the colcon-installed node as `ros2 run` starts it, and the
options the stress harness runs it with."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest

from labcl_ros.harness.stress import RunOptions


@pytest.fixture(scope="session")
def node_command(colcon_install: Path, ros2_run_command: Callable[..., list[str]]) -> list[str]:
    """`ros2 run labcl_ros labcl_node`, resolved in the colcon install."""
    return ros2_run_command(colcon_install, "labcl_node")


@pytest.fixture(scope="module")
def module_options(node_command: list[str], installed_env: dict[str, str], tiny_checkpoint: Path,
                   tmp_path_factory: pytest.TempPathFactory) -> RunOptions:
    """The installed node with the tiny model on 128 px frames."""
    return RunOptions(command=node_command, model=str(tiny_checkpoint), size=128, warmup_s=0.5,
                      log_dir=tmp_path_factory.mktemp("node_logs"), startup_timeout=180.0, env=installed_env)


@pytest.fixture
def run_options(module_options: RunOptions, tmp_path: Path) -> RunOptions:
    """A copy of `module_options` for one test, logs kept in its tmp_path."""
    return dataclasses.replace(module_options, log_dir=tmp_path / "logs")
