"""Fixtures of the node tests: an rclpy context of the module's own."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import rclpy
from rclpy.context import Context


@pytest.fixture(scope="module")
def context() -> Iterator[Context]:
    """One rclpy context for a test module's nodes, shut down after its last test."""
    context = Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)
