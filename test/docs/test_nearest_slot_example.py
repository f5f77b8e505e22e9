"""docs/examples/nearest_slot.py, the planner-side example: its parsing reads the node's
`parking_slots` cloud exactly, it picks the nearest slot, and it runs as a ROS node over DDS."""

from __future__ import annotations

import importlib.util
import os
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from labcl_ros.config import DetectorConfig, GeometryConfig
from labcl_ros.detector import Detection, image_slots
from labcl_ros.ros.messages import parking_slot_cloud, slot_points
from labcl_ros.structures import SHAPE_L, SHAPE_T, SLOT_PARALLEL, SLOT_PERPENDICULAR, Junctions, Slots
from labcl_ros.vehicle_frame import VehicleFrame

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "nearest_slot.py"
HEADER = Header(stamp=Time(sec=7, nanosec=250), frame_id="base_link")
DEADLINE_S = 120.0  # start-up and discovery on a busy machine; only for failing instead of hanging

_spec = importlib.util.spec_from_file_location("labcl_example_nearest_slot", EXAMPLE)
example = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(example)


def _scene(config: DetectorConfig) -> Detection:
    """A perpendicular slot ahead and a parallel slot on the right (see test/ros/test_messages.py)."""
    junctions = Junctions(x=[0.35, 0.65, 0.8, 0.8], y=[0.4, 0.4, 0.25, 0.75],
                          direction=[-np.pi / 2, -np.pi / 2, 0.0, 0.0],
                          shape=[SHAPE_T, SHAPE_T, SHAPE_T, SHAPE_L], score=[0.9, 0.8, 0.7, 0.95])
    return Detection(junctions, image_slots(junctions, (600, 600), config), (600, 600))


def test_read_points_is_the_node_layout() -> None:
    config = DetectorConfig()
    frame = VehicleFrame.from_detection(_scene(config), config)
    cloud = deserialize_message(serialize_message(parking_slot_cloud(frame, HEADER)), PointCloud2)
    got, want = example.read_points(cloud), slot_points(cloud)
    assert got.dtype.names == want.dtype.names and len(got) == len(want) == 2
    for name in want.dtype.names:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


@pytest.mark.parametrize(("origin_u", "kind", "centre"), [
    (-1.0, SLOT_PERPENDICULAR, (3.5, 0.0)),  # the car at the image centre: the slot ahead is nearer
    (540.0, SLOT_PARALLEL, (0.0, 1.0 - 1.1)),  # the car near the right edge: the parallel slot is
])
def test_nearest_slot(origin_u: float, kind: int, centre: tuple[float, float]) -> None:
    config = DetectorConfig(geometry=GeometryConfig(origin_u=origin_u))
    slot = example.nearest_slot(parking_slot_cloud(VehicleFrame.from_detection(_scene(config), config), HEADER))
    assert int(slot["kind"]) == kind
    assert (float(slot["x"]), float(slot["y"])) == pytest.approx(centre, abs=1e-5)
    assert example.describe(slot).startswith(example.KINDS[kind])


def test_no_slot() -> None:
    empty = Detection(Junctions.empty(), Slots.empty(), (600, 600))
    frame = VehicleFrame.from_detection(empty, DetectorConfig())
    assert example.nearest_slot(parking_slot_cloud(frame, HEADER)) is None


def test_the_example_runs_as_a_node(child_process, ros_node) -> None:
    """The file as a user runs it, in its own process, reading a cloud published over DDS."""
    config = DetectorConfig()
    cloud = parking_slot_cloud(VehicleFrame.from_detection(_scene(config), config), HEADER)
    process = child_process([sys.executable, str(EXAMPLE), "--ros-args", "-r", "parking_slots:=/example_slots"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=dict(os.environ))
    node, _ = ros_node("labcl_test_slot_publisher")
    lines: list[str] = []
    publisher = node.create_publisher(PointCloud2, "/example_slots", QoSProfile(depth=5))
    selector = selectors.DefaultSelector()
    selector.register(process.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + DEADLINE_S
    while not any("nearest:" in line for line in lines):
        assert time.monotonic() < deadline and process.poll() is None, "".join(lines)
        if publisher.get_subscription_count() > 0:
            publisher.publish(cloud)  # again until it is heard: matching is not instant on both sides
        if selector.select(timeout=0.5):
            lines.append(process.stderr.readline())
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=DEADLINE_S) == 0
    (line,) = [line for line in lines if "nearest:" in line][:1]
    assert "perpendicular slot at (3.50, 0.00) m, heading in 0 deg, 3.00 m wide, 5.00 m deep" in line
    assert "in base_link at 7.000000250" in line


def test_the_node_page_shows_the_example_as_it_is() -> None:
    """docs/node.md's excerpt of the example is the example's own code, not a copy that drifts."""
    page = (EXAMPLE.parents[1] / "node.md").read_text()
    section = page[page.index("### Slots for a planner"):]
    excerpt = section[section.index("```python\n") + len("```python\n"):section.index("\n```\n")]
    assert "def nearest_slot" in excerpt and excerpt in EXAMPLE.read_text()
