"""The DDS transport every node process starts with (tdcr_core.node_main.udp_only_transport)."""

from pathlib import Path

from tdcr_core.node_main import udp_only_transport


def test_localhost_discovery_moves_to_the_udp_profile():
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}
    udp_only_transport(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    profile = Path(env["FASTRTPS_DEFAULT_PROFILES_FILE"])
    text = profile.read_text()
    assert "<useBuiltinTransports>false</useBuiltinTransports>" in text and "<type>UDPv4</type>" in text
    assert "SHM" not in text.replace("shared-memory", "")
    assert "<address>127.0.0.1</address>" in text  # discovery only by unicast to this host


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
