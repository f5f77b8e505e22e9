"""Waiting for a condition in the ROS tests: for failing instead of hanging on a busy machine,
never for asserting on time. Also the waits the node tests share: a parameter service's answer and
a /diagnostics report."""

from __future__ import annotations

import time
from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

DEADLINE_S = 60.0


def wait_for(condition: Callable[[], bool], what: str, timeout: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def set_parameters(client: AsyncParameterClient, **values) -> list:
    """Set `values` through the node's parameter service (an executor spins the client's node); the
    results, one per value."""
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    wait_for(future.done, "the set_parameters service")
    return future.result().results


def diagnostics_when(statuses: list[DiagnosticStatus], wanted: dict[str, str]) -> dict[str, str]:
    """The values of the first status in `statuses` (a list a /diagnostics subscription fills)
    that holds all of `wanted` (a node reports once a second, so a report may lag its state)."""
    def find() -> dict[str, str] | None:
        for status in list(statuses):
            values = {kv.key: kv.value for kv in status.values}
            if wanted.items() <= values.items():
                return values
        return None

    wait_for(lambda: find() is not None, f"a diagnostics report with {wanted}")
    return find()
