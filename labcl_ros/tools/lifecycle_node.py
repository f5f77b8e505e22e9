"""`labcl_lifecycle_node`: `labcl_node` as a managed node, for a lifecycle manager
(`ros2 run labcl_ros labcl_lifecycle_node --ros-args ...`). It starts unconfigured; see
docs/lifecycle.md.

  labcl_lifecycle_node --ros-args --params-file config/labcl.yaml -r image:=/camera/avm/image_raw
"""

from __future__ import annotations

import argparse
import sys

from labcl_ros.ros.lifecycle_node import LabclLifecycleNode
from labcl_ros.tools.node import EPILOG as NODE_EPILOG
from labcl_ros.tools.node import run

PROG = "labcl_lifecycle_node"
EPILOG = """\
The node is named labcl_node, like labcl_node, with its parameters and topics (below), and starts
unconfigured: a lifecycle manager (or `ros2 lifecycle set /labcl_node configure`, then `activate`)
loads the model and switches it on. model_path, device, backend and the other parameters read only
in labcl_node can be set while it is unconfigured: cleanup, set, configure, activate swaps the model.

""" + NODE_EPILOG.replace("labcl_node --ros-args", f"{PROG} --ros-args")


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(
        prog=PROG, description="LaB-CL parking-slot detection as a managed (lifecycle) node: around-view images in, "
        "junctions and slots out while active. All settings are ROS parameters (see config/labcl.yaml).",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)


def main(argv: list[str] | None = None) -> int:
    return run(PROG, build_parser(), LabclLifecycleNode, argv)


if __name__ == "__main__":
    sys.exit(main())
