"""NOT RUN HERE: the launch packages (launch, launch_ros) and nav2_lifecycle_manager are not on
PyPI, so this file has never been started in this repository's tests; the node it starts has
(test/ros/test_lifecycle_node.py drives it through the same lifecycle services the manager calls).

labcl_lifecycle_node (through labcl.launch.py, with its arguments) under Nav2's lifecycle manager:
with autostart the manager configures and activates it at start; its `manage_nodes` service
pauses (deactivates) and resumes it, see docs/lifecycle.md.

  ros2 launch labcl_ros labcl_lifecycle.launch.py image:=/camera/avm/image_raw
  ros2 launch labcl_ros labcl_lifecycle.launch.py image:=/camera/avm/image_raw autostart:=false
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    launch_dir = Path(get_package_share_directory("labcl_ros")) / "launch"
    return LaunchDescription([
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure and activate the node at start"),
        # image, params_file and fastdds_profile given to this file pass on to labcl.launch.py.
        IncludeLaunchDescription(PythonLaunchDescriptionSource(str(launch_dir / "labcl.launch.py")),
                                 launch_arguments={"executable": "labcl_lifecycle_node"}.items()),
        Node(
            package="nav2_lifecycle_manager",
            executable="lifecycle_manager",
            name="lifecycle_manager_perception",
            parameters=[{
                "node_names": ["labcl_node"],
                "autostart": LaunchConfiguration("autostart"),
                # labcl_node (rclpy) offers no bond; 0 turns the manager's bond check off.
                "bond_timeout": 0.0,
            }],
            output="screen",
        ),
    ])
