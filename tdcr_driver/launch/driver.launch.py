"""Start the driver alone on a full ROS 2 Jazzy install.

    ros2 launch tdcr_driver driver.launch.py                      # simulated robot
    ros2 launch tdcr_driver driver.launch.py backend:=plc         # the PLC of tdcr_core's config/plc_registers.yaml
    ros2 launch tdcr_driver driver.launch.py autostart:=true      # configure and activate at once

Otherwise bring it up with `ros2 lifecycle set /tdcr/driver configure` and `... activate`.
Parameters come from config/driver.yaml; the arguments override backend and autostart.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode
from launch_ros.parameter_descriptions import ParameterValue

from tdcr_core.topics import NAMESPACE


def generate_launch_description():
    parameters = os.path.join(get_package_share_directory("tdcr_driver"), "config", "driver.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value=NAMESPACE, description="namespace of the driver"),
        DeclareLaunchArgument("backend", default_value="sim", choices=["sim", "plc"],
                              description="sim: MuJoCo robot; plc: motor PLC over Modbus/TCP"),
        DeclareLaunchArgument("autostart", default_value="false", choices=["true", "false"],
                              description="configure and activate at start"),
        LifecycleNode(
            package="tdcr_driver", executable="driver_node", name="driver",
            namespace=LaunchConfiguration("namespace"), output="screen",
            parameters=[parameters, {
                "backend": LaunchConfiguration("backend"),
                "autostart": ParameterValue(LaunchConfiguration("autostart"), value_type=bool),
            }],
        ),
    ])
