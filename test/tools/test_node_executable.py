"""The colcon-installed `labcl_node`, started the way `ros2 run labcl_ros labcl_node` starts it:
frames in over DDS, detections back, then Ctrl-C (SIGINT) or SIGTERM ends it cleanly; and the
installed `labcl_lifecycle_node`, driven over its lifecycle services."""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

from labcl_ros.imaging import encode_raw
from labcl_ros.ros.messages import byte_array, cloud_points
from labcl_ros.ros.spinning import BackgroundSpin

pytestmark = pytest.mark.slow
DEADLINE_S = 120.0  # start-up includes importing torch; only for failing instead of hanging
# Only for a node that ignores the signal (it would hang for ever): a busy machine takes seconds to
# exit. That the worker does not hold the exit is test_node.py's test_destroying_the_node_ends_its_worker.
EXIT_WITHIN_S = 60.0

_spec = importlib.util.spec_from_file_location("labcl_test_lifecycle_client",
                                               Path(__file__).parents[1] / "ros" / "lifecycle_client.py")
lifecycle = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lifecycle)


def assert_clean_exit(process: subprocess.Popen, stop_signal: int) -> None:
    """Send `stop_signal`; the process must exit with 0 and no traceback."""
    process.send_signal(stop_signal)
    try:
        _, stderr = process.communicate(timeout=EXIT_WITHIN_S)
    except subprocess.TimeoutExpired:
        process.kill()
        raise AssertionError(f"{process.args[0]} did not exit within {EXIT_WITHIN_S} s of {stop_signal!r}") from None
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr


def _frame(index: int) -> Image:
    image = np.random.default_rng(index).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    step, data = encode_raw(image, "rgb8")
    message = Image(height=96, width=128, encoding="rgb8", step=step, data=byte_array(data))
    message.header.stamp.sec = 500 + index
    return message


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_installed_node_answers_and_stops_on_signal(colcon_install: Path, installed_env: dict, ros2_run_command,
                                                    tiny_checkpoint: Path, stop_signal: int, child_process,
                                                    ros_node) -> None:
    params_file = colcon_install / "share" / "labcl_ros" / "config" / "labcl.yaml"
    command = ros2_run_command(
        colcon_install, "labcl_node", "--ros-args", "--params-file", str(params_file),
        "-p", f"model_path:={tiny_checkpoint}", "-p", "device:=cpu", "-p", "decode.score_threshold:=0.0",
        "-r", "image:=/test_camera/image")
    process = child_process(command, env=installed_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node, context = ros_node("labcl_process_test")
    answers: dict[int, PointCloud2] = {}
    node.create_subscription(PointCloud2, "junctions", lambda m: answers.setdefault(m.header.stamp.sec, m),
                             QoSProfile(depth=10))
    publisher = node.create_publisher(Image, "/test_camera/image", QoSProfile(depth=5))

    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin_until(condition, seconds: float) -> bool:
        deadline = time.monotonic() + seconds
        while not condition():
            assert process.poll() is None, f"labcl_node exited early: {process.communicate()[1]}"
            if time.monotonic() > deadline:
                return False
            executor.spin_once(timeout_sec=0.05)
        return True

    index = 0

    def publish_until_answered() -> None:
        """A new frame every half second until one of them is answered."""
        nonlocal index
        first, started = index, time.monotonic()
        while True:
            publisher.publish(_frame(index))
            index += 1
            if spin_until(lambda: any(stamp >= 500 + first for stamp in answers), 0.5):
                return
            assert time.monotonic() - started < DEADLINE_S, "labcl_node never answered"

    def subscribed_reliable() -> bool:
        return any(info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                   for info in node.get_subscriptions_info_by_topic(publisher.topic_name))

    # The node may answer on its first (best-effort) subscription, then resubscribe reliable to
    # follow us, losing a frame sent meanwhile: once an answer has come through the reliable
    # subscription, none is lost.
    publish_until_answered()
    assert spin_until(subscribed_reliable, DEADLINE_S), "labcl_node did not follow our reliable publisher"
    publish_until_answered()
    for _ in range(2):
        publisher.publish(_frame(index))
        assert spin_until(lambda i=index: 500 + i in answers, DEADLINE_S), f"frame {index} not answered"
        index += 1
    cloud = answers[500 + index - 1]
    assert cloud.header.frame_id == "base_link" and cloud.width > 0  # every cell is a junction at 0.0
    assert np.isfinite(cloud_points(cloud)["x"]).all()

    assert_clean_exit(process, stop_signal)


def test_installed_node_refuses_a_missing_model(colcon_install: Path, installed_env: dict, ros2_run_command,
                                                tmp_path: Path) -> None:
    command = ros2_run_command(colcon_install, "labcl_node", "--ros-args", "-p",
                               f"model_path:={tmp_path / 'missing.pt'}")
    result = subprocess.run(command, env=installed_env, capture_output=True, text=True, timeout=DEADLINE_S)
    assert result.returncode == 1
    assert result.stderr.strip() == f"labcl_node: error: {tmp_path / 'missing.pt'}: checkpoint file not found"


def test_installed_lifecycle_node_starts_unconfigured_and_stops_on_signal(colcon_install: Path, installed_env: dict,
                                                                          ros2_run_command, tiny_checkpoint: Path,
                                                                          child_process, ros_node) -> None:
    """`ros2 run labcl_ros labcl_lifecycle_node`: named labcl_node, unconfigured until a manager
    configures it (test/ros/test_lifecycle_node.py drives every transition of it)."""
    command = ros2_run_command(colcon_install, "labcl_lifecycle_node", "--ros-args", "-r", "__ns:=/installed_lifecycle",
                               "-p", f"model_path:={tiny_checkpoint}", "-p", "device:=cpu")
    process = child_process(command, env=installed_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node, context = ros_node("labcl_lifecycle_process_test")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with BackgroundSpin(executor):
        client = lifecycle.LifecycleClient(node, "/installed_lifecycle/labcl_node")
        assert process.poll() is None
        assert client.state() == "unconfigured"
        client.walk("configure", "activate")
        assert client.state() == "active"
    assert_clean_exit(process, signal.SIGINT)
