"""NOT RUN HERE: the launch packages (launch, launch_ros) and nav2_lifecycle_manager are not on
PyPI, so this file has never been started in this repository's tests; the node it starts has
(test/ros/test_lifecycle_node.py drives it through the same lifecycle services the manager calls).

labcl_lifecycle_node under Nav2's lifecycle manager: with autostart the manager configures and
activates it at start; `manage_nodes` pauses (deactivates) and resumes it, see docs/lifecycle.md.

  ros2 launch labcl_ros labcl_lifecycle.launch.py image:=/camera/avm/image_raw
  ros2 launch labcl_ros labcl_lifecycle.launch.py image:=/camera/avm/image_raw autostart:=false
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory("labcl_ros")) / "config"
    profile = LaunchConfiguration("fastdds_profile")
    return LaunchDescription([
        DeclareLaunchArgument("image", default_value="/camera/image_raw",
                              description="sensor_msgs/Image topic of the around-view camera"),
        DeclareLaunchArgument("params_file", default_value=str(config / "labcl.yaml"),
                              description="labcl_node parameters (ROS params file)"),
        DeclareLaunchArgument("autostart", default_value="true",
                              description="configure and activate the node at start"),
        DeclareLaunchArgument("fastdds_profile", default_value=str(config / "fastdds_large_shm.xml"),
                              description="Fast DDS XML profile for the node's process"),
        Node(
            package="labcl_ros",
            executable="labcl_lifecycle_node",
            name="labcl_node",
            parameters=[LaunchConfiguration("params_file")],
            remappings=[("image", LaunchConfiguration("image"))],
            additional_env={"FASTRTPS_DEFAULT_PROFILES_FILE": profile, "FASTDDS_DEFAULT_PROFILES_FILE": profile},
            output="screen",
            emulate_tty=True,
        ),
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
