"""Start labcl_node with its params file, a remap of `image`, and the large shared-memory Fast DDS
profile (so its debug image reaches best-effort subscribers in other processes).

  ros2 launch labcl_ros labcl.launch.py image:=/camera/avm/image_raw
  ros2 launch labcl_ros labcl.launch.py image:=/camera/avm/image_raw params_file:=/path/to/my_labcl.yaml

`executable:=labcl_lifecycle_node` starts the managed node instead (labcl_lifecycle.launch.py).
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
                              description="sensor_msgs/Image topic of the around-view camera (with "
                                          "compressed: true the node reads <image>/compressed)"),
        DeclareLaunchArgument("params_file", default_value=str(config / "labcl.yaml"),
                              description="labcl_node parameters (ROS params file)"),
        DeclareLaunchArgument("fastdds_profile", default_value=str(config / "fastdds_large_shm.xml"),
                              description="Fast DDS XML profile for the node's process"),
        DeclareLaunchArgument("executable", default_value="labcl_node",
                              description="labcl_node, or labcl_lifecycle_node for a lifecycle manager"),
        Node(
            package="labcl_ros",
            executable=LaunchConfiguration("executable"),
            name="labcl_node",
            parameters=[LaunchConfiguration("params_file")],
            remappings=[("image", LaunchConfiguration("image"))],
            # Fast DDS 2.x (Jazzy) reads the first name, 3.x the second; only this process is affected.
            additional_env={"FASTRTPS_DEFAULT_PROFILES_FILE": profile, "FASTDDS_DEFAULT_PROFILES_FILE": profile},
            output="screen",
            emulate_tty=True,
        ),
    ])
