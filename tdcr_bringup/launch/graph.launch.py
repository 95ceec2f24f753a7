"""Launch one of the graphs of config/graphs.yaml on a full ROS 2 Jazzy install.

    ros2 launch tdcr_bringup graph.launch.py graph:=sim_neural
    ros2 launch tdcr_bringup graph.launch.py graph:=real_neural model_dir:=/path/to/your/model

The same description drives `make demo`, so the two cannot drift apart. The driver is a
managed node: configure and activate it (`ros2 lifecycle set /tdcr/driver configure`, then
`activate`), then enable the controller (`ros2 service call /tdcr/<controller>/enable
std_srvs/srv/SetBool "{data: true}"`).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

from tdcr_bringup.graphs import graph_names, load_graph
from tdcr_core.topics import NAMESPACE


def _nodes(context):
    graph = LaunchConfiguration("graph").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context)
    model_dir = LaunchConfiguration("model_dir").perform(context)
    actions = []
    for spec in load_graph(graph, namespace=namespace):
        if spec.key == "neural_controller":
            spec.parameters["model_dir"] = model_dir
        node_class = LifecycleNode if spec.lifecycle else Node
        actions.append(node_class(
            package=spec.package, executable=spec.executable, name=spec.name, namespace=spec.namespace,
            parameters=[str(p) for p in spec.parameter_files] + [spec.parameters],
            remappings=list(spec.remappings.items()), output="screen",
        ))
    return actions


def generate_launch_description():
    shipped_model = os.path.join(get_package_share_directory("tdcr_bringup"), "models", "cpu")
    return LaunchDescription([
        DeclareLaunchArgument("graph", default_value="sim_neural", choices=graph_names(),
                              description="graph of config/graphs.yaml to start"),
        DeclareLaunchArgument("namespace", default_value=NAMESPACE, description="namespace of all nodes"),
        DeclareLaunchArgument("model_dir", default_value=shipped_model,
                              description="exported model for the neural controller (default: the shipped cpu model)"),
        OpaqueFunction(function=_nodes),
    ])
