"""Input adapters: one message of a mocap driver -> pose samples (stamp [s], p (3,), quat xyzw (4,)).

ROS-free: an adapter only reads message fields; the bridge node imports the message class it names.
To support another driver, add a function here and an entry to ADAPTERS.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


def stamp_seconds(stamp):
    """builtin_interfaces/Time -> seconds [s]."""
    return stamp.sec + stamp.nanosec * 1e-9


def _pose_sample(stamp, pose):
    position, orientation = pose.position, pose.orientation
    return (stamp_seconds(stamp), np.array([position.x, position.y, position.z]),
            np.array([orientation.x, orientation.y, orientation.z, orientation.w]))


def _pose_stamped(message, rigid_body_name):
    return [_pose_sample(message.header.stamp, message.pose)]


def _rigid_bodies(message, rigid_body_name):
    # mocap4r2_msgs/RigidBodies: header + rigidbodies[] (rigid_body_name, markers, pose)
    return [_pose_sample(message.header.stamp, body.pose) for body in message.rigidbodies
            if body.rigid_body_name == rigid_body_name]


@dataclass(frozen=True)
class Adapter:
    """How to read pose samples out of one mocap driver's message type."""

    message_type: str  # "package/msg/Type"
    needs_rigid_body_name: bool
    extract: Callable  # (message, rigid_body_name) -> list of samples

    def samples(self, message, rigid_body_name=""):
        """Pose samples (stamp [s], p (3,) [m], quat (4,) xyzw) of one message, for `rigid_body_name`
        where the message carries several bodies."""
        return self.extract(message, rigid_body_name)


ADAPTERS = {
    "pose_stamped": Adapter("geometry_msgs/msg/PoseStamped", False, _pose_stamped),  # vrpn_mocap, ...
    "rigid_bodies": Adapter("mocap4r2_msgs/msg/RigidBodies", True, _rigid_bodies),  # mocap4r2 drivers
}


def get_adapter(kind, rigid_body_name=""):
    """The adapter named `kind`; checks that a rigid body name is given where one is needed."""
    if kind not in ADAPTERS:
        raise ValueError(f"unknown input_adapter {kind!r}; known: {', '.join(sorted(ADAPTERS))}")
    adapter = ADAPTERS[kind]
    if adapter.needs_rigid_body_name and not rigid_body_name:
        raise ValueError(f"input_adapter {kind!r} needs the parameter rigid_body_name")
    return adapter
