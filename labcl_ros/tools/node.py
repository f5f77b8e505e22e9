"""`labcl_node`: the perception node (`ros2 run labcl_ros labcl_node --ros-args ...`).

  labcl_node --ros-args --params-file config/labcl.yaml -r image:=/camera/avm/image_raw
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

import rclpy
from rclpy.exceptions import InvalidTopicNameException, ParameterException
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from labcl_ros.config import ConfigError
from labcl_ros.detector import DeviceError
from labcl_ros.model.checkpoint import CheckpointError
from labcl_ros.ros.node import LabclNode, spin

PROG = "labcl_node"
EPILOG = """\
topics:
  subscribes  image (sensor_msgs/Image) or, with compressed:=true, image/compressed (CompressedImage)
  publishes   junctions and parking_slots (sensor_msgs/PointCloud2), slot_poses (geometry_msgs/PoseArray),
              slots (visualization_msgs/MarkerArray), debug_image (sensor_msgs/Image, with
              publish_debug_image:=true), /diagnostics

examples:
  labcl_node --ros-args --params-file config/labcl.yaml -r image:=/camera/avm/image_raw
  labcl_node --ros-args -p model_path:=runs/ps2/best.pt -p device:=cuda -p publish_debug_image:=true
  ros2 param set /labcl_node decode.score_threshold 0.6      # at run time

Frames larger than about 0.5 MB sent best effort between processes need the Fast DDS profile
config/fastdds_large_shm.xml in the publishing process (see docs/node.md).
"""


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=PROG, description="LaB-CL parking-slot detection node: around-view images in, junctions and slots out. "
        "All settings are ROS parameters (see config/labcl.yaml).",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)


def run(prog: str, parser: argparse.ArgumentParser, make_node: Callable[[], Node], argv: list[str] | None) -> int:
    """Check the arguments, start ROS and the node, spin until Ctrl-C or SIGTERM: 0, or 1 with one
    line on stderr when the node cannot start, 2 for bad arguments."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        other_args = remove_ros_args([prog, *argv])[1:]
    except Exception as exc:  # noqa: BLE001 - rcl reports bad --ros-args (e.g. a missing params file) as RCLError
        print(f"{prog}: error: invalid ROS arguments: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    parser.parse_args(other_args)
    rclpy.init(args=[prog, *argv])
    try:
        node = make_node()
    except (CheckpointError, DeviceError, ConfigError, ParameterException, InvalidTopicNameException,
            ValueError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 1
    try:
        spin(node)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    return run(PROG, build_parser(), LabclNode, argv)


if __name__ == "__main__":
    sys.exit(main())
