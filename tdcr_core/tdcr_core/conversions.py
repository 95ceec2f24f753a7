"""Message <-> array conversions for the topics of docs/architecture.md (SI units, tdcr_base).

Imports only message classes (no rclpy node code), so cores and tests can use it anywhere:

    motor_state  <-> (l (9,), v (9,))          motor_state_to_arrays / make_motor_state
    Pose         <-> (p (3,), rotvec (3,))     pose_to_arrays / make_pose
    PoseStamped  <-> (p, rotvec)               pose_to_arrays(msg.pose) / make_pose_stamped
    ReferenceWindow <-  (N, 6) [p, rotvec]     make_reference (a typed message)
    its CDR bytes   <-> (N, 6) [p, rotvec]     read_reference / reference_bytes (raw subscribe and publish)
    MotorCommand <-  u (9,)                    make_motor_command / command_to_array

Stamps are builtin_interfaces/Time messages; stamp_to_seconds / seconds_to_stamp convert.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseStamped

from tdcr_core import quaternions
from tdcr_core.bags import decode_reference, reference_cdr, stamp_to_ns
from tdcr_core.observation import BASE_FRAME, DT, N_MOTORS, POSE_DIM, quat_to_rotvec, rotvec_to_quat
from tdcr_msgs.msg import MotorCommand, MotorState, ReferenceWindow


def stamp_to_seconds(stamp: Time) -> float:
    """A builtin_interfaces/Time as seconds [s]."""
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_stamp(seconds: float) -> Time:
    """A builtin_interfaces/Time for `seconds` [s], rounded to the nanosecond."""
    nanoseconds = int(round(float(seconds) * 1e9))
    return Time(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def _vector(name, values, size):
    array = np.asarray(values, float)
    if array.shape != (size,):
        raise ValueError(f"{name} must have {size} values, got shape {array.shape}")
    return array


def motor_state_to_arrays(msg: MotorState) -> tuple[np.ndarray, np.ndarray]:
    """(l, v) (9,) each [m, m/s] from a tdcr_msgs/MotorState."""
    return _vector("motor_state.position", msg.position, N_MOTORS), _vector("motor_state.velocity", msg.velocity,
                                                                           N_MOTORS)


def make_motor_state(position: np.ndarray, velocity: np.ndarray, stamp: Time | None = None) -> MotorState:
    """A tdcr_msgs/MotorState from l (9,) [m] and v (9,) [m/s]; ValueError for a wrong shape."""
    msg = MotorState()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.position = [float(v) for v in _vector("position", position, N_MOTORS)]
    msg.velocity = [float(v) for v in _vector("velocity", velocity, N_MOTORS)]
    return msg


def pose_to_arrays(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(p (3,) [m], rotvec (3,) [rad]) of a geometry_msgs/Pose, the quaternion normalised.

    ValueError for a non-finite position or a quaternion that is not finite or has (near) zero
    norm: such a pose is refused here, where the message is converted, so no caller ever turns
    it into a rotation. In plain floats (tdcr_core.quaternions): the controllers convert a tip
    pose at every tick, on the path from the mocap frame to the command.
    """
    position, orientation = pose.position, pose.orientation
    p = (position.x, position.y, position.z)
    q = (orientation.x, orientation.y, orientation.z, orientation.w)
    if not all(map(math.isfinite, p)):
        raise ValueError(f"pose.position is not finite: {list(p)}")
    # Scaled by the largest component first, so huge finite components cannot overflow the norm.
    scale = max(map(abs, q)) if all(map(math.isfinite, q)) else math.nan
    if not scale > 1e-9:
        raise ValueError(f"pose.orientation is not a usable quaternion: {list(q)}")
    return np.array(p), np.array(quaternions.to_rotvec(quaternions.normalized([v / scale for v in q])))


def make_pose(position: np.ndarray, rotvec: np.ndarray) -> Pose:
    """A geometry_msgs/Pose from p (3,) [m] and rotvec (3,) [rad]; ValueError for a wrong shape."""
    pose = Pose()
    p = _vector("position", position, 3)
    q = rotvec_to_quat(_vector("rotvec", rotvec, 3))
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
    return pose


def make_pose_stamped(position: np.ndarray, rotvec: np.ndarray, stamp: Time | None = None,
                      frame_id: str = BASE_FRAME) -> PoseStamped:
    """A geometry_msgs/PoseStamped in `frame_id` from p (3,) [m] and rotvec (3,) [rad]."""
    msg = PoseStamped()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose = make_pose(position, rotvec)
    return msg


def read_reference(raw: bytes) -> tuple[Time, float, np.ndarray]:
    """(stamp, dt [s], window (N, 6) [p, rotvec]) of a serialized ReferenceWindow; ValueError for a bad one.

    The nodes that take in a window at every tick subscribe to its bytes (a raw subscription):
    reading them as one array is ~10x cheaper than rclpy building N_F Pose objects to convert.
    """
    stamp_ns, frame_id, dt, poses = decode_reference(raw)
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec), dt, _reference_window(poses, dt, frame_id)


def reference_bytes(window: np.ndarray, stamp: Time, dt: float = DT, frame_id: str = BASE_FRAME) -> bytes:
    """A serialized ReferenceWindow from (N, 6) [p, rotvec], for Publisher.publish (see read_reference)."""
    return reference_cdr(stamp_to_ns(stamp), window, dt, frame_id)


def _reference_window(rows, dt, frame_id):
    """(N, 6) [p, rotvec] of a window's rows (N, 7) [x, y, z, qx, qy, qz, qw], one rotation conversion for all."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"reference dt must be positive, got {dt}")
    if frame_id not in ("", BASE_FRAME):
        raise ValueError(f"reference must be in {BASE_FRAME}, got frame {frame_id!r}")
    q = rows[:, 3:]
    with np.errstate(invalid="ignore"):
        scale = np.where(np.isfinite(rows).all(axis=1), np.max(np.abs(q), axis=1, initial=0.0), np.nan)
    usable = scale > 1e-9
    if not usable.all():  # pose_to_arrays names what is wrong with the first bad pose
        k = int(np.argmin(usable))
        pose = Pose()
        (pose.position.x, pose.position.y, pose.position.z, pose.orientation.x, pose.orientation.y,
         pose.orientation.z, pose.orientation.w) = (float(v) for v in rows[k])
        try:
            pose_to_arrays(pose)
        except ValueError as error:
            raise ValueError(f"reference poses[{k}]: {error}") from None
    if len(rows) == 0:
        return np.zeros((0, POSE_DIM))
    q = q / scale[:, None]
    return np.hstack([rows[:, :3], quat_to_rotvec(q / np.linalg.norm(q, axis=1, keepdims=True))])


def make_reference(window: np.ndarray, stamp: Time | None = None, dt: float = DT,
                   frame_id: str = BASE_FRAME) -> ReferenceWindow:
    """A ReferenceWindow from (N, 6) [p, rotvec]: poses[k] is the target at stamp + (k + 1) dt."""
    window = np.asarray(window, float)
    if window.ndim != 2 or window.shape[1] != POSE_DIM:
        raise ValueError(f"reference window must have shape (N, {POSE_DIM}), got {window.shape}")
    msg = ReferenceWindow()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.dt = float(dt)
    quats = rotvec_to_quat(window[:, 3:]).reshape(-1, 4)  # one conversion for the whole window
    for x, y, z, qx, qy, qz, qw in np.hstack([window[:, :3], quats]).tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
        msg.poses.append(pose)
    return msg


def make_motor_command(u: np.ndarray, stamp: Time | None = None) -> MotorCommand:
    """A tdcr_msgs/MotorCommand from u (9,) [m/s]; ValueError for a wrong shape."""
    msg = MotorCommand()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.velocity = [float(v) for v in _vector("command", u, N_MOTORS)]
    return msg


def command_to_array(msg: MotorCommand) -> np.ndarray:
    """u (9,) [m/s] of a tdcr_msgs/MotorCommand; ValueError for a wrong length."""
    return _vector("motor_command.velocity", msg.velocity, N_MOTORS)
