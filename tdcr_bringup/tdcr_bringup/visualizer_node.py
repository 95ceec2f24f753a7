"""Visualizer node: what rviz2 and Foxglove draw of the robot, in tdcr_base.

    subscribes  backbone (geometry_msgs/PoseArray; the simulated driver's true body chain),
                motor_state (PCC shape when no backbone arrives: the real robot), tip_pose, reference
    publishes   visualization/backbone (visualization_msgs/MarkerArray: backbone line, tip sphere),
                visualization/tip_path, visualization/reference_path (nav_msgs/Path: the traces of
                the tip and of the reference's first pose), visualization/reference_window
                (nav_msgs/Path: the current window of N_f poses)

All at `rate` (5 Hz). The logic lives in tdcr_bringup.visualization; configs for rviz2
(config/tdcr.rviz) and Foxglove (config/foxglove_layout.json) ship in the package share.
The Path messages keep their PoseStamped objects between publishes (a trace builds only the
poses of its new points, the window moves its poses), so a publish does not rebuild hundreds
of messages that did not change.
"""

import sys
import time
from collections import deque

import numpy as np
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path
from rclpy.node import Node
from visualization_msgs.msg import Marker, MarkerArray

from tdcr_bringup.node_schemas import VISUALIZER
from tdcr_bringup.visualization import VisualizerState
from tdcr_core.conversions import read_reference
from tdcr_core.node_main import run_node
from tdcr_core.observation import BASE_FRAME
from tdcr_core.parameters import load
from tdcr_core.qos import INPUT_QOS
from tdcr_core.topics import BACKBONE, MOTOR_STATE, REFERENCE, TIP_POSE, VISUALIZATION_BACKBONE, VISUALIZATION_PATHS
from tdcr_msgs.msg import MotorState, ReferenceWindow

COLORS = {"plant": (0.1, 0.45, 0.85), "pcc": (0.95, 0.55, 0.1)}  # true body chain blue, PCC estimate orange


def _point(xyz):
    from geometry_msgs.msg import Point

    return Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


class PathMessage:
    """A nav_msgs/Path in tdcr_base whose PoseStamped objects live on between publishes.

    Every pose shares the path's header (one stamp assignment per publish) and has the identity
    orientation; `show` moves the existing poses to new points instead of building new ones."""

    def __init__(self):
        self.message = Path()
        self.message.header.frame_id = BASE_FRAME

    def _pose(self, xyz):
        pose = PoseStamped()
        pose.header = self.message.header
        position = pose.pose.position
        position.x, position.y, position.z = xyz
        pose.pose.orientation.w = 1.0
        return pose

    def show(self, points, stamp):
        """The path through points (n, 3) [m], stamped `stamp`."""
        points = np.asarray(points, float).reshape(-1, 3).tolist()
        poses = self.message.poses
        del poses[len(points):]
        for pose, xyz in zip(poses, points):
            position = pose.pose.position
            position.x, position.y, position.z = xyz
        poses.extend(self._pose(xyz) for xyz in points[len(poses):])
        self.message.header.stamp = stamp
        return self.message


class TracePath(PathMessage):
    """The Path of a visualization.Trace: each publish builds only the poses of the points the
    trace kept since the previous one (a ring of poses as long as the trace)."""

    def __init__(self, trace):
        super().__init__()
        self._trace = trace
        self._ring = deque(maxlen=trace.max_points)
        self._seen = 0  # trace.kept at the previous publish

    def update(self, stamp):
        """The trace's path now, stamped `stamp`."""
        self._ring.extend(self._pose(xyz) for xyz in self._trace.newest(self._trace.kept - self._seen).tolist())
        self._seen = self._trace.kept
        if len(self._ring) != len(self._trace):  # the trace was cleared: its old points are gone
            self._ring.clear()
            self._ring.extend(self._pose(xyz) for xyz in self._trace.points().tolist())
        self.message.poses = list(self._ring)
        self.message.header.stamp = stamp
        return self.message


class Visualizer(Node):
    """Markers and paths of the robot for rviz2 and Foxglove (module docstring)."""

    def __init__(self):
        super().__init__("visualizer")
        values = load(self, VISUALIZER)
        rate = values["rate"]
        self.state = VisualizerState(values["trace_points"], values["backbone_timeout"])
        self._path_messages = {"tip_path": TracePath(self.state.tip_trace),
                               "reference_path": TracePath(self.state.reference_trace),
                               "reference_window": PathMessage()}
        self._markers = self.create_publisher(MarkerArray, VISUALIZATION_BACKBONE, 10)
        self._paths = {name: self.create_publisher(Path, topic, 10) for name, topic in VISUALIZATION_PATHS.items()}
        self.create_subscription(PoseArray, BACKBONE, self._on_backbone, INPUT_QOS)
        self.create_subscription(MotorState, MOTOR_STATE, lambda m: self.state.on_motor_state(m.position), INPUT_QOS)
        self.create_subscription(PoseStamped, TIP_POSE, self._on_tip, INPUT_QOS)
        self.create_subscription(ReferenceWindow, REFERENCE, self._on_reference, INPUT_QOS, raw=True)
        self.create_timer(1.0 / rate, self._publish)

    def _on_backbone(self, msg):
        self.state.on_backbone(time.monotonic(), [(p.position.x, p.position.y, p.position.z) for p in msg.poses])

    def _on_tip(self, msg):
        self.state.on_tip((msg.pose.position.x, msg.pose.position.y, msg.pose.position.z))

    def _on_reference(self, raw):
        try:
            self.state.on_reference(read_reference(raw)[2][:, :3])
        except ValueError as error:
            self.get_logger().warning(f"reference ignored: {error}", throttle_duration_sec=2.0)

    def _publish(self):
        stamp = self.get_clock().now().to_msg()
        points, source = self.state.backbone(time.monotonic())
        if points is not None:
            r, g, b = COLORS[source]
            line = Marker(ns="backbone", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
            line.scale.x = 0.008
            tip = Marker(ns="backbone", id=1, type=Marker.SPHERE, action=Marker.ADD)
            tip.scale.x = tip.scale.y = tip.scale.z = 0.02
            tip.pose.position = _point(points[-1])
            line.points = [_point(p) for p in points]
            for marker in (line, tip):
                marker.header.stamp, marker.header.frame_id = stamp, BASE_FRAME
                marker.pose.orientation.w = 1.0
                marker.color.r, marker.color.g, marker.color.b, marker.color.a = r, g, b, 1.0
            self._markers.publish(MarkerArray(markers=[line, tip]))
        paths = self._path_messages
        self._paths["tip_path"].publish(paths["tip_path"].update(stamp))
        self._paths["reference_path"].publish(paths["reference_path"].update(stamp))
        self._paths["reference_window"].publish(paths["reference_window"].show(self.state.window, stamp))


def main(args=None):
    """Run the visualizer node until SIGINT or SIGTERM; returns the exit status."""
    return run_node("visualizer", Visualizer, args)


if __name__ == "__main__":
    sys.exit(main())
