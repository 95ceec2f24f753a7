"""The visualizer and /diagnostics on the simulated graph: the backbone markers follow the plant."""

import numpy as np
import pytest

from tdcr_core.diagnostics import DIAGNOSTICS_TOPIC
from tdcr_core.observation import BASE_FRAME
from tdcr_core.topics import BACKBONE, VISUALIZATION_BACKBONE, VISUALIZATION_PATHS
from tdcr_testing.graph_helpers import Observer, launch_graph

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]


def _points(msg):
    return np.array([(p.x, p.y, p.z) for p in msg.points])


def test_markers_follow_the_plant_and_every_node_reports_diagnostics(ros_context, launch_node):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Path
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import Marker, MarkerArray

    nodes = launch_graph(launch_node, "sim_jacobian", {"driver_sim": {"autostart": True},
                                                       "reference": {"trajectory": "line", "speed": 2.5}})
    observer = Observer(ros_context, "visualization_observer")
    qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=50)
    seen = {"markers": [], "bodies": [], "tip_path": [], "window": [], "diagnostics": {}}

    def on_markers(msg):
        lines = [m for m in msg.markers if m.type == Marker.LINE_STRIP]
        if lines:
            seen["markers"].append(_points(lines[0]))

    def on_diagnostics(msg):
        for status in msg.status:
            seen["diagnostics"][status.name.split(":")[0]] = status

    observer.node.create_subscription(MarkerArray, VISUALIZATION_BACKBONE, on_markers, qos)
    observer.node.create_subscription(
        PoseArray, BACKBONE,
        lambda m: seen["bodies"].append(np.array([(p.position.x, p.position.y, p.position.z) for p in m.poses])), qos)
    observer.node.create_subscription(Path, VISUALIZATION_PATHS["tip_path"], lambda m: seen["tip_path"].append(m), qos)
    observer.node.create_subscription(Path, VISUALIZATION_PATHS["reference_window"],
                                      lambda m: seen["window"].append(m), qos)
    observer.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, qos)
    try:
        observer.wait_for(lambda: seen["markers"] and seen["bodies"]
                          and {"driver", "jacobian_controller", "mocap_bridge"} <= set(seen["diagnostics"]),
                          90.0, "backbone markers and the diagnostics of driver, controller and bridge",
                          nodes.values())
        start = seen["markers"][-1]
        assert np.allclose(start[0], 0.0) and start[-1][2] > 0.7, "the robot starts upright"
        assert seen["diagnostics"]["jacobian_controller"].message.startswith("idle")
        observer.enable("jacobian_controller", nodes.values())
        # The tip moves towards the line's start; the markers must show it.
        observer.wait_for(lambda: np.linalg.norm(seen["markers"][-1][-1] - start[-1]) > 0.02, 60.0,
                          "the backbone markers to show the tip moving 20 mm", nodes.values())
        latest = seen["markers"][-1]
        # Every marker line is one of the plant's body chains the driver sent (not an estimate).
        # (The driver's chain may reach this node after the visualizer's markers drawn from it.)
        observer.wait_for(lambda: any(body.shape == latest.shape and np.allclose(body, latest, atol=1e-6)
                                      for body in seen["bodies"]), 5.0,
                          "the driver's body chain the latest markers were drawn from", nodes.values())
        observer.wait_for(lambda: seen["tip_path"] and len(seen["tip_path"][-1].poses) > 10
                          and seen["window"] and len(seen["window"][-1].poses) == 50, 30.0,
                          "a tip trace and a reference window", nodes.values())
        trace = np.array([(p.pose.position.x, p.pose.position.y, p.pose.position.z)
                          for p in seen["tip_path"][-1].poses])
        assert np.all(trace[:, 2] > 0.6) and seen["tip_path"][-1].header.frame_id == BASE_FRAME
        observer.wait_for(lambda: "running" in seen["diagnostics"]["driver"].message, 30.0,
                          "the driver's diagnostics to say running", nodes.values())
        driver = {kv.key: kv.value for kv in seen["diagnostics"]["driver"].values}
        assert driver["enabled"] == "True" and driver["stop_reason"] == ""
    finally:
        observer.destroy()
