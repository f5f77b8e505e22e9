"""The background spin stops before nodes are destroyed: no callback runs on a destroyed handle."""

from __future__ import annotations

import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from std_msgs.msg import String

from labcl_ros.ros.spinning import BackgroundSpin


def test_stop_then_destroy_never_races_a_busy_timer() -> None:
    """A 1 ms timer publishing, as the node's diagnostics timer does, stopped and destroyed 50
    times: with `executor.spin` in a thread, shut down and destroyed at once, a loop like this one
    raised in that thread (once in 50 on a quiet machine; InvalidHandle in the suite on a busy one)."""
    errors: list[BaseException] = []
    previous, threading.excepthook = threading.excepthook, lambda args: errors.append(args.exc_value)
    context = Context()
    rclpy.init(context=context)
    try:
        for _ in range(50):
            node = rclpy.create_node("labcl_spin_test", context=context)
            publisher = node.create_publisher(String, "spin_test", QoSProfile(depth=1))
            ticks = []
            node.create_timer(0.001, lambda publisher=publisher, ticks=ticks: (publisher.publish(String(data="x")),
                                                                        ticks.append(1)))
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            with BackgroundSpin(executor):
                deadline = time.monotonic() + 10.0
                while len(ticks) < 5:
                    assert time.monotonic() < deadline, "the timer never fired"
                    time.sleep(0.001)
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        threading.excepthook = previous
    assert errors == []


def test_the_loop_ends_when_the_context_shuts_down_and_stop_is_safe_unstarted() -> None:
    context = Context()
    rclpy.init(context=context)
    spinner = BackgroundSpin(SingleThreadedExecutor(context=context)).start()
    rclpy.shutdown(context=context)
    spinner._thread.join(timeout=10.0)
    assert not spinner._thread.is_alive()
    spinner.stop()
    other = Context()
    rclpy.init(context=other)
    BackgroundSpin(SingleThreadedExecutor(context=other)).stop()  # never started: only the shutdown
    rclpy.shutdown(context=other)
