"""The mocap bridge on its own, for a full ROS 2 install (the graphs in tdcr_bringup start it too).

    ros2 launch tdcr_mocap_bridge mocap_bridge.launch.py mocap_topic:=/vrpn_mocap/tdcr_tip/pose
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tdcr_core.topics import NAMESPACE


def generate_launch_description():
    default_parameters = os.path.join(get_package_share_directory("tdcr_mocap_bridge"), "config",
                                      "mocap_bridge.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value=NAMESPACE, description="namespace of the TDCR graph"),
        DeclareLaunchArgument("params_file", default_value=default_parameters,
                              description="mocap_bridge parameter file"),
        DeclareLaunchArgument("mocap_topic", default_value="mocap/pose",
                              description="topic of the mocap driver (message type set by input_adapter)"),
        Node(
            package="tdcr_mocap_bridge",
            executable="mocap_bridge",
            name="mocap_bridge",
            namespace=LaunchConfiguration("namespace"),
            parameters=[LaunchConfiguration("params_file")],
            remappings=[("mocap/pose", LaunchConfiguration("mocap_topic"))],
            output="screen",
        ),
    ])
