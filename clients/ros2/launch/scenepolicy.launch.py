"""Start the scenepolicy node with a parameter file:

    ros2 launch scenepolicy_ros2 scenepolicy.launch.py
    ros2 launch scenepolicy_ros2 scenepolicy.launch.py params_file:=/path/to/my_robot.yaml use_sim_time:=true

The API key is not a parameter: export SCENEPOLICY_API_KEY before launching (the node inherits the
environment), or set api_key_file in the parameter file.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("scenepolicy_ros2"), "config", "scenepolicy.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameter file of the scenepolicy node"),
        DeclareLaunchArgument("use_sim_time", default_value="false",
                              description="stamp labels and maps with the simulation clock (/clock)"),
        Node(package="scenepolicy_ros2", executable="scenepolicy_node", name="scenepolicy", output="screen",
             parameters=[LaunchConfiguration("params_file"), {"use_sim_time": LaunchConfiguration("use_sim_time")}]),
    ])
