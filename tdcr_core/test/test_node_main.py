"""How every node process starts: the DDS transport (tdcr_core.node_main.udp_only_transport), the
subscriptions that take what is waiting (take_waiting_messages) and the garbage collector's view
of the start-up (run_node)."""

import gc
import os
import signal
import time
import xml.etree.ElementTree as ElementTree

import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from tdcr_core import node_main
from tdcr_core.node_main import take_waiting_messages, udp_only_transport

FASTDDS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"


def test_localhost_discovery_moves_to_the_udp_profile():
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    udp_only_transport(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    profile = ElementTree.parse(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    assert [t.text for t in profile.iter(f"{FASTDDS}type")] == ["UDPv4"]  # the one transport
    assert [b.text for b in profile.iter(f"{FASTDDS}useBuiltinTransports")] == ["false"]  # no shared memory
    peers = profile.find(f".//{FASTDDS}initialPeersList")
    assert [a.text for a in peers.iter(f"{FASTDDS}address")] == ["127.0.0.1"]  # discovery on this host only
    assert profile.find(f".//{FASTDDS}metatrafficUnicastLocatorList") is not None  # no multicast group


def test_wider_discovery_keeps_its_range_with_udp_as_the_only_builtin_transport():
    for env in ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, {}):
        before = dict(env)
        udp_only_transport(env)
        assert env == {**before, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "FASTDDS_BUILTIN_TRANSPORTS": "DEFAULT"}
    udp_only_transport(env)
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == "DEFAULT"  # the user's choice


def test_the_users_own_dds_setup_is_left_alone():
    for env in ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
                {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "10.0.0.2"},
                {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        before = dict(env)
        udp_only_transport(env)
        assert env == before


def test_a_subscription_takes_every_message_still_waiting_after_its_own():
    """Five messages delivered over DDS and acknowledged, but not yet taken (as when the middleware
    reported fewer arrivals than came): the next callback takes them all, in order, after its own."""
    rclpy.init()
    try:
        node = rclpy.create_node("backlog_probe")
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
        received = []
        subscription = node.create_subscription(Int32, "backlog_probe", lambda msg: received.append(msg.data), qos)
        publisher = node.create_publisher(Int32, "backlog_probe", qos)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() < 1:  # discovery
            assert time.monotonic() < deadline, "the subscription was never matched"
            time.sleep(0.01)
        for data in range(5):
            publisher.publish(Int32(data=data))
        assert publisher.wait_for_all_acked(Duration(seconds=10))  # all five wait in the subscription
        take_waiting_messages(subscription)
        subscription.callback(Int32(data=-1))  # the message an executor's event took
        assert received == [-1, 0, 1, 2, 3, 4]
        subscription.callback(Int32(data=5))  # nothing waits now: only its own
        assert received == [-1, 0, 1, 2, 3, 4, 5]
    finally:
        rclpy.try_shutdown()


def test_the_node_loop_runs_with_the_start_up_frozen_for_the_garbage_collector(monkeypatch):
    """Also: the subscriptions the node was built with take what is waiting (the test above)."""
    # This process's DDS settings stay as they are for the other tests.
    monkeypatch.setattr(node_main, "udp_only_transport", lambda: None)
    frozen_in_loop, callbacks = [], []

    def make_node():
        node = rclpy.create_node("gc_probe")
        node.probe = [object() for _ in range(1000)]  # start-up state the node keeps
        subscription = node.create_subscription(Int32, "gc_probe", callbacks.append, 10)
        callbacks.append(subscription.callback)

        def tick():
            frozen_in_loop.append(gc.get_freeze_count())
            callbacks.append(subscription.callback)
            os.kill(os.getpid(), signal.SIGINT)  # stop as an operator does

        node.create_timer(0.01, tick)
        return node

    frozen_before = gc.get_freeze_count()
    try:
        assert node_main.run_node("gc_probe", make_node) == 0
    finally:
        gc.unfreeze()
    assert frozen_in_loop and frozen_in_loop[0] >= frozen_before + 1000
    assert callbacks[1].__name__ == "take_all" and callbacks[0] is not callbacks[1]
