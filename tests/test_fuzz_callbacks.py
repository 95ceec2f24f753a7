"""Every subscriber callback fed with generated bad messages (hypothesis), in-process.

The nodes are the real ones, constructed in this process on an isolated domain with their
package parameter files; the test calls their subscription callbacks directly, interleaved with
valid traffic, and records what they publish or apply (a pass-through recorder in front of the
publisher or the backend). Bad input: NaN, inf, huge values, wrong array lengths (a fixed-size
array takes any length in Python; only in-process callers can deliver one, see docs/driver.md),
zero or non-unit quaternions, wrong frame_id, stamps far in the future or past. Properties: no
callback raises (a raise would end the node's spin), every motor command applied or published
is finite with |u_i| <= u_max and zero sum per section, and the node still works on valid input
afterwards.
"""

import copy
import time

import numpy as np
import pytest
import yaml
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tdcr_core import pcc
from tdcr_core.conversions import make_motor_state, make_pose_stamped, make_reference, reference_bytes, seconds_to_stamp
from tdcr_core.observation import DT, N_F
from tdcr_core.resources import config_path
from tdcr_core.trajectories import straight_pose
from tdcr_testing.graph_helpers import command_violations
from tdcr_testing.tiny_model import WATCH_OFF, tiny_model_dir

# The generated values reach 1.7e308: a node's norm of such a vector overflows to inf, which it refuses.
pytestmark = [pytest.mark.ros, pytest.mark.timeout(240),
              pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")]

FUZZ = settings(max_examples=60)  # randomness, deadline and database come from the profile (tdcr_testing.fixtures)
PARAMETER_FILES = [("tdcr_driver", "driver.yaml"), ("tdcr_mocap_bridge", "mocap_bridge.yaml"),
                   ("tdcr_controller", "jacobian_controller.yaml"), ("tdcr_controller", "neural_controller.yaml"),
                   ("tdcr_controller", "reference.yaml"), ("tdcr_bringup", "recorder.yaml")]

# -- generated input --------------------------------------------------------------------------
bad_float = st.one_of(st.floats(), st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1.7e308, 5e-324]))
some_float = st.one_of(st.floats(-1.0, 1.0), bad_float)
vector9 = st.one_of(st.lists(some_float, min_size=9, max_size=9), st.lists(some_float, min_size=0, max_size=12))
frame_id = st.one_of(st.sampled_from(["", "tdcr_base", "mocap", "world"]), st.text(max_size=12))
# A stamp: an offset [s] from the current tick, or an absolute (sec, nanosec) anywhere in the type's range.
stamp = st.one_of(st.floats(-0.1, 0.1), st.sampled_from([-1e6, -3600.0, 3600.0, 1e6]),
                  st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1)))


def as_stamp(spec, now):
    from builtin_interfaces.msg import Time

    if isinstance(spec, tuple):
        return Time(sec=spec[0], nanosec=spec[1])
    return seconds_to_stamp(max(now + spec, 0.0))


@st.composite
def pose_fields(draw):
    return {"position": draw(st.lists(some_float, min_size=3, max_size=3)),
            "orientation": draw(st.one_of(st.just([0.0, 0.0, 0.0, 1.0]), st.lists(some_float, min_size=4, max_size=4))),
            "stamp": draw(stamp), "frame_id": draw(frame_id)}


def make_pose_message(fields, now):
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.stamp = as_stamp(fields["stamp"], now)
    msg.header.frame_id = fields["frame_id"]
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in fields["position"])
    (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
     msg.pose.orientation.w) = (float(v) for v in fields["orientation"])
    return msg


@st.composite
def motor_state_fields(draw):
    return {"position": draw(vector9), "velocity": draw(vector9), "stamp": draw(stamp), "frame_id": draw(frame_id)}


def make_motor_state_message(fields, now):
    from tdcr_msgs.msg import MotorState

    msg = MotorState()
    msg.header.stamp = as_stamp(fields["stamp"], now)
    msg.header.frame_id = fields["frame_id"]
    msg.position = np.array(fields["position"], float)
    msg.velocity = np.array(fields["velocity"], float)
    return msg


@st.composite
def reference_fields(draw):
    poses = draw(st.one_of(st.integers(0, 3), st.just(N_F)))
    return {"poses": [draw(pose_fields()) for _ in range(min(poses, 3))] + [None] * max(poses - 3, 0),
            "dt": draw(st.one_of(st.just(DT), bad_float)), "stamp": draw(stamp), "frame_id": draw(frame_id)}


def make_reference_message(fields, now, target):
    msg = make_reference(np.repeat(target[None], len(fields["poses"]), axis=0), as_stamp(fields["stamp"], now))
    msg.header.frame_id = fields["frame_id"]
    msg.dt = float(fields["dt"])
    for k, pose in enumerate(fields["poses"]):
        if pose is not None:
            msg.poses[k] = make_pose_message(pose, now).pose
    return msg


# A raw reference subscription hands over whatever bytes arrived: a cut window, or noise.
WINDOW_BYTES = reference_bytes(np.repeat(straight_pose()[None], N_F, axis=0), seconds_to_stamp(1.0))
reference_bytes_cut = st.one_of(st.integers(0, len(WINDOW_BYTES) - 1).map(lambda n: WINDOW_BYTES[:n]),
                                st.binary(max_size=96))


class Recording:
    """Stands in front of a publisher (or a backend's write) and keeps a copy of what passes."""

    def __init__(self, target, method="publish"):
        self._target, self._method, self.items = target, method, []

    def __getattr__(self, name):
        return getattr(self._target, name)

    def publish(self, msg):
        self.items.append(copy.deepcopy(msg))  # a node may reuse its message object
        return self._target.publish(msg)

    def write_velocity(self, velocity):
        self.items.append(np.array(velocity, float))
        return self._target.write_velocity(velocity)


@pytest.fixture
def in_process(ros_domain_id, tmp_path, monkeypatch):
    """init(overrides): initialise rclpy's default context on the test's domain with the packages'
    parameter files plus {node name: {parameter: value}}; shut down after the test."""
    import rclpy

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

    def init(overrides=None):
        extra = tmp_path / "fuzz_parameters.yaml"
        nodes = {name: {"ros__parameters": values} for name, values in (overrides or {}).items()}
        extra.write_text(yaml.safe_dump(nodes))
        args = ["--ros-args"]
        for path in [*(config_path(package, name) for package, name in PARAMETER_FILES), extra]:
            args += ["--params-file", str(path)]
        rclpy.init(args=args, domain_id=ros_domain_id)

    yield init
    rclpy.try_shutdown()


def wall_now():
    return time.time()


# -- driver ------------------------------------------------------------------------------------
def test_driver_motor_command_callback(in_process):
    from rclpy.lifecycle import TransitionCallbackReturn

    from tdcr_core.qos import create_command_publisher
    from tdcr_driver.driver_node import DriverNode
    from tdcr_msgs.msg import MotorCommand

    in_process({"driver": {"mocap": False}})
    node = DriverNode()
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    applied = Recording(node._backend)
    node._backend = applied
    try:
        @FUZZ
        @given(vector9, stamp, frame_id)
        def feed(velocity, stamp_spec, frame):
            msg = MotorCommand()
            msg.header.stamp, msg.header.frame_id = as_stamp(stamp_spec, wall_now()), frame
            msg.velocity = np.array(velocity, float)
            node._on_command(msg)
            node._tick(time.monotonic(), node.get_clock().now().nanoseconds)
            assert not command_violations(applied.items[-3:])

        feed()
        assert not command_violations(applied.items)
        good = np.array([2.0, -1.0, -1.0, 0.0, 0.0, 0.0, 1.0, -0.5, -0.5]) * 1e-3
        _, sender = create_command_publisher(node, MotorCommand)  # the driver applies claimed commands only
        msg = MotorCommand()
        msg.header.frame_id = sender
        msg.velocity = good
        node._on_command(msg)
        node._tick(time.monotonic(), node.get_clock().now().nanoseconds)
        np.testing.assert_allclose(applied.items[-1], good)
    finally:
        node.trigger_shutdown()
        node.destroy_node()


# -- mocap bridge ------------------------------------------------------------------------------
class BridgeFeed:
    """Valid 120 Hz samples and 50 Hz ticks of a still tip, on the node's clock."""

    def __init__(self, node):
        self.node = node
        self.tips = Recording(node._tip_pub)
        node._tip_pub = self.tips
        self.ticks = set()
        self.last = 0.0

    def valid(self, seconds):
        from geometry_msgs.msg import PoseStamped

        from tdcr_msgs.msg import MotorState

        start = max(wall_now(), self.last + 1e-3)
        for i in range(int(seconds * 120)):
            t = start + i / 120.0
            msg = PoseStamped()
            msg.header.stamp = seconds_to_stamp(t)
            msg.pose.position.z, msg.pose.orientation.w = 0.768, 1.0
            self.node._on_mocap(msg)
            if i % 5 == 2:  # a tick between samples, every 2.4 frames on average
                tick = MotorState()
                tick.header.stamp = seconds_to_stamp(t - 0.004)
                self.ticks.add((tick.header.stamp.sec, tick.header.stamp.nanosec))
                self.node._on_tick(tick)
            self.last = t

    def check(self):
        for msg in self.tips.items:
            p, q = msg.pose.position, msg.pose.orientation
            assert msg.header.frame_id == "tdcr_base"
            assert np.all(np.isfinite([p.x, p.y, p.z, q.x, q.y, q.z, q.w]))
            assert abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1.0) < 1e-6
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec) in self.ticks, "tip_pose of a tick never sent"


def test_bridge_mocap_and_motor_state_callbacks(in_process):
    from tdcr_mocap_bridge.bridge_node import MocapBridge

    in_process()
    events = st.one_of(pose_fields().map(lambda f: ("mocap", f)), motor_state_fields().map(lambda f: ("tick", f)))

    @FUZZ
    @given(st.lists(events, min_size=1, max_size=6))
    def fuzz(batch):
        node = MocapBridge()
        try:
            feed = BridgeFeed(node)
            feed.valid(0.1)
            for kind, fields in batch:
                if kind == "mocap":
                    node._on_mocap(make_pose_message(fields, feed.last))
                else:
                    msg = make_motor_state_message(fields, feed.last)
                    feed.ticks.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
                    node._on_tick(msg)
            node._resolve()
            node._publish_diagnostics()
            before = len(feed.tips.items)
            feed.valid(0.2)  # valid input is bridged again
            feed.check()
            assert len(feed.tips.items) > before, node._resampler.diagnostics()
        finally:
            node.destroy_node()

    fuzz()


# -- controllers -------------------------------------------------------------------------------
class ControllerFeed:
    """Valid ticks of a robot at rest: motor_state, the reference window 5 mm away, the tip pose."""

    def __init__(self, node):
        self.node = node
        self.commands = Recording(node._command_pub)
        node._command_pub = self.commands
        self.clock = wall_now()
        self.target = straight_pose() + np.array([0.005, 0.0, -0.001, 0.0, 0.0, 0.0])

    def next_stamp(self):
        self.clock = max(self.clock + DT, wall_now())
        return self.clock

    def valid(self, ticks):
        lengths = np.zeros(9)
        p, phi = pcc.forward_kinematics(lengths)
        for _ in range(ticks):
            stamp = seconds_to_stamp(self.next_stamp())
            self.node._on_motor_state(make_motor_state(lengths, np.zeros(9), stamp))
            self.node._on_reference(reference_bytes(np.repeat(self.target[None], N_F, axis=0), stamp))
            self.node._on_tip_pose(make_pose_stamped(p, phi, stamp))
            self.node._on_check()

    def published(self):
        return [np.array(m.velocity) for m in self.commands.items]


def fuzz_controller(make_node, max_examples=FUZZ.max_examples):
    """Per example: a fresh controller node, enabled on valid ticks, then a batch of bad and valid
    messages, then (after its timeouts) a new enable and valid ticks, which must move again."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header
    from std_srvs.srv import SetBool

    events = st.one_of(motor_state_fields().map(lambda f: ("motor_state", f)),
                       pose_fields().map(lambda f: ("tip_pose", f)),
                       st.floats(-1.0, 1.0).map(lambda offset: ("tip_pose_stale", offset)),  # [s] from this tick
                       reference_fields().map(lambda f: ("reference", f)),
                       reference_bytes_cut.map(lambda b: ("reference_bytes", b)),
                       st.just(("enable", None)), st.just(("valid", None)))

    future_pose = {"position": [0.0, 0.0, 0.7], "orientation": [0.0, 0.0, 0.0, 1.0], "stamp": 3600.0, "frame_id": ""}

    @settings(FUZZ, max_examples=max_examples)
    @given(st.lists(events, min_size=1, max_size=8))
    @example([("tip_pose", future_pose)] * 5 + [("valid", None)])  # early poses must not push out the next tick's
    def fuzz(batch):
        node = make_node()
        try:
            feed = ControllerFeed(node)
            feed.valid(3)
            node.loop.enable()
            for kind, fields in batch:
                now = feed.next_stamp()
                if kind == "motor_state":
                    node._on_motor_state(make_motor_state_message(fields, now))
                elif kind == "tip_pose":
                    node._on_tip_pose(make_pose_message(fields, now))
                elif kind == "tip_pose_stale":
                    node._on_stale_tip_pose(Header(stamp=seconds_to_stamp(now + fields)))
                elif kind == "reference":
                    node._on_reference(serialize_message(make_reference_message(fields, now, feed.target)))
                elif kind == "reference_bytes":
                    node._on_reference(fields)
                elif kind == "enable":
                    node._on_enable(SetBool.Request(data=True), SetBool.Response())
                else:
                    feed.valid(1)
                node._on_check()
            assert not command_violations(feed.published())
            time.sleep(LOOP_TIMEOUT)
            node._on_check()
            node.loop.enable()
            before = len(feed.commands.items)
            feed.valid(12)
            moving = [u for u in feed.published()[before:] if np.any(u)]
            assert moving, f"no motion on valid input after bad input: {node.loop.state} {node.loop.reason}"
            assert not command_violations(feed.published())
        finally:
            node.destroy_node()

    fuzz()


LOOP_TIMEOUT = 0.15  # [s] longer than the loop's pose_timeout and input_timeout

# Found by the randomized fuzz: a tip pose whose quaternion is NaN (or inf, or zero) used to reach
# the loop as a NaN rotation vector, and scipy raised "Found zero norm quaternions" while the tick's
# error was computed, ending the node's spin. Such a pose is now refused where it is converted.
UNUSABLE_ORIENTATIONS = [[np.nan, 0.0, 0.0, 1.0], [0.0, np.inf, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0],
                         [1e300, -1.7e308, np.nan, 5e-324]]


def unusable_tip_orientation_holds(make_node, orientation):
    """A tick whose tip pose has an unusable quaternion: no raise, zero velocity for that tick, and
    the controller moves again on valid input."""
    node = make_node()
    try:
        feed = ControllerFeed(node)
        feed.valid(3)
        node.loop.enable()
        feed.valid(3)  # the loop has a target: the next answer computes a rotation error
        now = feed.next_stamp()
        pose = {"position": [0.0, 0.0, 0.7], "orientation": orientation, "stamp": 0.0, "frame_id": "tdcr_base"}
        stamp = seconds_to_stamp(now)
        node._on_motor_state(make_motor_state(np.zeros(9), np.zeros(9), stamp))
        node._on_reference(reference_bytes(np.repeat(feed.target[None], N_F, axis=0), stamp))
        node._on_tip_pose(make_pose_message(pose, now))
        time.sleep(LOOP_TIMEOUT)
        node._on_check()
        assert not np.any(feed.published()[-1]), "the tick without a usable pose was answered with motion"
        node.loop.enable()
        before = len(feed.commands.items)
        feed.valid(12)
        assert any(np.any(u) for u in feed.published()[before:]), f"{node.loop.state} {node.loop.reason}"
        assert not command_violations(feed.published())
    finally:
        node.destroy_node()


@pytest.mark.parametrize("orientation", UNUSABLE_ORIENTATIONS)
def test_jacobian_controller_refuses_an_unusable_tip_orientation(in_process, orientation):
    from tdcr_controller import jacobian_node
    from tdcr_controller.controller_node import ControllerNode

    in_process()
    unusable_tip_orientation_holds(lambda: ControllerNode("jacobian_controller", "jacobian", jacobian_node.make_core),
                                   orientation)


@pytest.mark.parametrize("orientation", UNUSABLE_ORIENTATIONS[:1])
def test_neural_controller_refuses_an_unusable_tip_orientation(in_process, tmp_path_factory, orientation):
    from tdcr_controller import neural_node
    from tdcr_controller.controller_node import ControllerNode

    in_process({"neural_controller": {"model_dir": str(tiny_model_dir(tmp_path_factory)), **WATCH_OFF}})
    unusable_tip_orientation_holds(lambda: ControllerNode("neural_controller", "neural", neural_node.make_core),
                                   orientation)


def test_jacobian_controller_callbacks(in_process):
    from tdcr_controller import jacobian_node
    from tdcr_controller.controller_node import ControllerNode

    in_process()
    fuzz_controller(lambda: ControllerNode("jacobian_controller", "jacobian", jacobian_node.make_core))


def test_neural_controller_callbacks(in_process, tmp_path_factory):
    from tdcr_controller import neural_node
    from tdcr_controller.controller_node import ControllerNode

    in_process({"neural_controller": {"model_dir": str(tiny_model_dir(tmp_path_factory)), **WATCH_OFF}})
    fuzz_controller(lambda: ControllerNode("neural_controller", "neural", neural_node.make_core), max_examples=40)


# -- reference node ----------------------------------------------------------------------------
def test_reference_node_callbacks(in_process):
    from tdcr_controller.reference_node import ReferenceNode
    from tdcr_core.conversions import read_reference
    from tdcr_msgs.msg import ControllerStatus

    in_process({"reference": {"start_on": "immediately"}})
    node = ReferenceNode()
    windows = Recording(node._publisher)
    node._publisher = windows
    clock = {"t": wall_now()}
    events = st.one_of(motor_state_fields().map(lambda f: ("tick", f)), pose_fields().map(lambda f: ("tip_pose", f)),
                       st.integers(0, 255).map(lambda s: ("status", s)), st.just(("valid", None)))
    try:
        @FUZZ
        @given(st.lists(events, min_size=1, max_size=8))
        def fuzz(batch):
            for kind, fields in batch:
                clock["t"] += DT
                if kind == "tick":
                    node._on_tick(make_motor_state_message(fields, clock["t"]))
                elif kind == "tip_pose":
                    node._on_tip_pose(make_pose_message(fields, clock["t"]))
                elif kind == "status":
                    node._on_status(ControllerStatus(state=fields))
                else:
                    node._on_tick(make_motor_state(np.zeros(9), np.zeros(9), seconds_to_stamp(clock["t"])))

        fuzz()
        for msg in windows.items:
            _, _, window = read_reference(msg)  # raises for a non-finite or malformed window
            assert window.shape == (N_F, 6)
    finally:
        node.destroy_node()


# -- recorder ----------------------------------------------------------------------------------
def test_recorder_callbacks_keep_every_message(in_process, tmp_path):
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import Reader

    from tdcr_bringup.recorder_node import RecorderNode
    from tdcr_core import bags
    from tdcr_msgs.msg import ControllerStatus, DriverStatus, MotorCommand

    in_process({"recorder": {"output_dir": str(tmp_path), "bag_name": "fuzz", "compress": True}})
    node = RecorderNode()
    written = {key: [] for key in bags.TOPICS}
    target = straight_pose()

    def command(fields, now):
        msg = MotorCommand()
        msg.header.stamp = as_stamp(fields["stamp"], now)
        msg.header.frame_id = fields["frame_id"]
        msg.velocity = np.array(fields["velocity"], float)
        return msg

    def controller_status(fields, now):
        msg = ControllerStatus(state=3, reason=fields["text"], position_error=float(fields["value"]))
        msg.header.stamp = as_stamp(fields["stamp"], now)
        return msg

    def driver_status(fields, now):
        msg = DriverStatus(stop_reason=fields["text"], command_age=float(fields["value"]))
        msg.header.stamp = as_stamp(fields["stamp"], now)
        return msg

    status_fields = st.fixed_dictionaries({"value": some_float, "text": frame_id, "stamp": stamp})
    builders = {
        "motor_state": (motor_state_fields(), make_motor_state_message),
        "motor_command": (motor_state_fields(), command),
        "tip_pose": (pose_fields(), make_pose_message),
        "reference": (reference_fields(), lambda f, now: make_reference_message(f, now, target)),
        "controller_status": (status_fields, controller_status),
        "driver_status": (status_fields, driver_status),
    }
    events = st.one_of(*(fields.map(lambda f, k=key: (k, f)) for key, (fields, _) in builders.items()))
    try:
        @FUZZ
        @given(st.lists(events, min_size=1, max_size=6))
        def fuzz(batch):
            for key, fields in batch:
                data = serialize_message(builders[key][1](fields, wall_now()))
                node._on_message(key, data)
                written[key].append(bytes(data))

        fuzz()
    finally:
        node.close()
        node.destroy_node()
    with Reader(tmp_path / "fuzz") as reader:
        read = {key: [] for key in bags.TOPICS}
        for connection, _, raw in reader.messages():
            read[connection.topic.rsplit("/", 1)[-1]].append(bytes(raw))
    assert read == written
    # Our reader takes the fixed-size topics with any values and stamps.
    fixed = [key for key in ("motor_state", "motor_command", "tip_pose") if written[key]]
    recording = bags.read_bag(tmp_path / "fuzz", topics=fixed, namespace="/")
    assert all(len(recording.streams[key]) == len(written[key]) for key in fixed)
