"""Reference node: publishes the reference window at every driver tick.

Subscribes motor_state (the tick), tip_pose (where the approach starts) and controller_status
(when to start); publishes reference (tdcr_msgs/ReferenceWindow, qos.REFERENCE_QOS) stamped
with each motor_state stamp, holding the next N_F desired tip poses after that tick, DT apart
(tdcr_core.observation: the window the controllers and the exported models read). Service
~/restart (std_srvs/Trigger) restarts the trajectory at the next tick. Parameters:
tdcr_controller.node_schemas.REFERENCE, values in config/reference.yaml; a bad value, or a
trajectory the robot cannot follow (trajectories.PathLimits), stops the node with one line.

    ros2 run tdcr_controller reference_node --ros-args -p trajectory:=B -p speed:=1.7
"""

import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from std_srvs.srv import Trigger

from tdcr_controller import node_schemas
from tdcr_core import parameters, trajectories
from tdcr_core.conversions import pose_to_arrays, reference_bytes, stamp_to_seconds
from tdcr_core.node_main import run_node
from tdcr_core.observation import DT, N_F
from tdcr_core.qos import INPUT_QOS, REFERENCE_QOS
from tdcr_core.topics import CONTROLLER_STATUS, MOTOR_STATE, REFERENCE, TIP_POSE
from tdcr_msgs.msg import ControllerStatus, MotorState, ReferenceWindow


class ReferenceNode(Node):
    """The reference window at every tick, from a trajectory started by a controller's enable (module docstring)."""

    def __init__(self):
        super().__init__("reference")
        values = parameters.load(self, node_schemas.REFERENCE)
        csv_file = values["csv_file"]
        name = values["trajectory"]
        limits = trajectories.PathLimits()

        def build(start_pose):
            if csv_file:
                return trajectories.load_csv(csv_file, start_pose=start_pose, limits=limits)
            trajectory = trajectories.make_trajectory(
                name, speed=values["speed"], seed=values["seed"], height=values["height"],
                center=tuple(values["center"]), size=values["size"], duration=values["duration"],
                start_pose=start_pose)
            times = trajectory.times
            violation = limits.violation(times, trajectory.poses[:, :3])
            if violation is not None:
                raise ValueError(f"trajectory {name} at t = {times[violation[0]]:.2f} s: {violation[1]}")
            return trajectory

        self.schedule = trajectories.ReferenceSchedule(build, values["start_on"])
        self._approach_from_tip = bool(values["approach_from_tip"])
        self._finished_logged = False
        self._publisher = self.create_publisher(ReferenceWindow, REFERENCE, REFERENCE_QOS)
        self.create_subscription(MotorState, MOTOR_STATE, self._on_tick, INPUT_QOS)
        self.create_subscription(PoseStamped, TIP_POSE, self._on_tip_pose, INPUT_QOS)
        self.create_subscription(ControllerStatus, CONTROLLER_STATUS, self._on_status, 10)
        self.create_service(Trigger, "~/restart", self._on_restart)
        source = csv_file or f"{name} at {values['speed']}x"
        when = "at the first tick" if values["start_on"] == "immediately" else "when a controller is enabled"
        self.get_logger().info(f"reference {source}: starts {when}; {N_F} poses every {DT} s")

    def _on_tick(self, msg):
        stamp = stamp_to_seconds(msg.header.stamp)
        started = self.schedule.trajectory
        window = self.schedule.window(stamp, N_F, DT)
        if self.schedule.trajectory is not started:
            self._finished_logged = False
            self.get_logger().info(f"trajectory {self.schedule.trajectory.name} started "
                                   f"({self.schedule.trajectory.duration:.1f} s)")
        if not self._finished_logged and self.schedule.finished(stamp):
            self._finished_logged = True
            self.get_logger().info("trajectory finished: holding its final pose")
        self._publisher.publish(reference_bytes(window, msg.header.stamp))  # serialized: no N_F Pose objects

    def _on_tip_pose(self, msg):
        if not self._approach_from_tip:
            return
        try:
            self.schedule.on_tip_pose(np.concatenate(pose_to_arrays(msg.pose)))
        except ValueError as error:
            self.get_logger().warning(f"tip_pose ignored: {error}", throttle_duration_sec=2.0)

    def _on_status(self, msg):
        self.schedule.on_controller_state(msg.state)

    def _on_restart(self, request, response):
        self.schedule.request_start()
        response.success, response.message = True, "trajectory restarts at the next tick"
        return response


def main(args=None):
    """Run the reference node until SIGINT or SIGTERM; returns the exit status."""
    return run_node("reference", ReferenceNode, args)


if __name__ == "__main__":
    sys.exit(main())
