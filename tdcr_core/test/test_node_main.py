"""How every node process starts: the DDS transport (tdcr_core.node_main.udp_only_transport) and
the garbage collector's view of the start-up (run_node)."""

import gc
import os
import signal
import xml.etree.ElementTree as ElementTree

import rclpy

from tdcr_core import node_main
from tdcr_core.node_main import udp_only_transport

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


def test_the_node_loop_runs_with_the_start_up_frozen_for_the_garbage_collector(monkeypatch):
    # This process's DDS settings stay as they are for the other tests.
    monkeypatch.setattr(node_main, "udp_only_transport", lambda: None)
    frozen_in_loop = []

    def make_node():
        node = rclpy.create_node("gc_probe")
        node.probe = [object() for _ in range(1000)]  # start-up state the node keeps

        def tick():
            frozen_in_loop.append(gc.get_freeze_count())
            os.kill(os.getpid(), signal.SIGINT)  # stop as an operator does

        node.create_timer(0.01, tick)
        return node

    frozen_before = gc.get_freeze_count()
    try:
        assert node_main.run_node("gc_probe", make_node) == 0
    finally:
        gc.unfreeze()
    assert frozen_in_loop and frozen_in_loop[0] >= frozen_before + 1000
