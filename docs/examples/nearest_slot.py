#!/usr/bin/env python3
"""What a parking planner reads from labcl_node: the nearest detected slot, from `parking_slots`.

    python3 docs/examples/nearest_slot.py                                  # beside a running labcl_node
    python3 docs/examples/nearest_slot.py --ros-args -r parking_slots:=/perception/parking_slots

Each message is one frame's slots, one point per slot (see docs/node.md): the centre `x`, `y`
and `yaw` (REP 103, in the message's frame_id: x forward, y left, yaw counter-clockwise from x)
are the pose to drive to, `yaw` pointing into the slot; `width`, `depth`, the entrance ends
`ax, ay, bx, by`, `kind`, `score`, and `junction_a`, `junction_b` (indices into the `junctions`
cloud with the same stamp). The `slot_poses` PoseArray holds the same slots, in the same order,
as poses. This reads the cloud through its own `fields`, with numpy and the message only, so it
needs nothing from labcl_ros.
"""

from __future__ import annotations

import math

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import PointCloud2, PointField

KINDS = ("perpendicular", "parallel", "slanted")
NUMPY_TYPES = {PointField.INT8: "i1", PointField.UINT8: "u1", PointField.INT16: "i2", PointField.UINT16: "u2",
               PointField.INT32: "i4", PointField.UINT32: "u4", PointField.FLOAT32: "f4", PointField.FLOAT64: "f8"}


def read_points(cloud: PointCloud2) -> np.ndarray:
    """The points of an unorganised cloud as a numpy structured array, laid out as its `fields` say."""
    order = ">" if cloud.is_bigendian else "<"
    dtype = np.dtype({"names": [f.name for f in cloud.fields],
                      "formats": [(order + NUMPY_TYPES[f.datatype], (f.count,)) if f.count > 1
                                  else order + NUMPY_TYPES[f.datatype] for f in cloud.fields],
                      "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_step})
    return np.frombuffer(bytes(cloud.data), dtype=dtype, count=cloud.width * cloud.height)


def nearest_slot(cloud: PointCloud2) -> np.void | None:
    """The slot whose centre is nearest the origin of the cloud's frame (the car, in base_link);
    None when the frame has no slot."""
    slots = read_points(cloud)
    if len(slots) == 0:
        return None
    return slots[int(np.argmin(np.hypot(slots["x"], slots["y"])))]


def describe(slot: np.void) -> str:
    def number(value: float, digits: int = 2) -> str:
        return f"{round(float(value), digits) + 0.0:.{digits}f}"  # + 0.0: no "-0.00"

    return (f"{KINDS[int(slot['kind'])]} slot at ({number(slot['x'])}, {number(slot['y'])}) m, "
            f"heading in {number(math.degrees(slot['yaw']), 0)} deg, {number(slot['width'])} m wide, "
            f"{number(slot['depth'])} m deep, score {number(slot['score'])}, entrance ({number(slot['ax'])}, "
            f"{number(slot['ay'])}) to ({number(slot['bx'])}, {number(slot['by'])}), "
            f"junctions {slot['junction_a']} and {slot['junction_b']}")


class NearestSlot(Node):
    """Logs the nearest slot of every `parking_slots` message; a planner would take
    (x, y, yaw) of `latest` as its goal."""

    def __init__(self, **kwargs) -> None:
        super().__init__("nearest_slot", **kwargs)
        self.latest: np.void | None = None
        self.create_subscription(PointCloud2, "parking_slots", self._on_slots, QoSProfile(depth=5))

    def _on_slots(self, cloud: PointCloud2) -> None:
        self.latest = nearest_slot(cloud)
        where = f"in {cloud.header.frame_id} at {cloud.header.stamp.sec}.{cloud.header.stamp.nanosec:09d}"
        self.get_logger().info(f"nearest: {describe(self.latest)} ({where})" if self.latest is not None
                               else f"no slot ({where})")


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = NearestSlot()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # Ctrl-C can shut the context down while rclpy sets up its next wait, which then fails:
        # that is the shutdown, not an error.
        if node.context.ok():
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
