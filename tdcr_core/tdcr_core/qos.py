"""QoS profiles of the graph's topics and the motor_command publisher that claims its sender:
one definition for the nodes (the names are tdcr_core.topics).

The liveliness lease makes a killed publisher count as gone within COMMAND_LIVELINESS_LEASE
instead of DDS's participant lease (about 20 s). A publisher that does not offer this lease (any
default-QoS publisher, e.g. a plain `ros2 topic pub`) is incompatible with the driver's
subscription and never delivers to it.
"""

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from tdcr_core.topics import COMMAND_LIVELINESS_LEASE, MOTOR_COMMAND, endpoint_id

# Streams: published reliable, subscribed best effort (which matches reliable and best-effort
# publishers alike). Depth 10: a process that was not scheduled for a few ticks still takes each
# tick in order (the neural core's state sees every tick, a recording has every command) and
# catches up in a few ms; depth 3 lost ticks on a loaded 2-core machine.
STREAM_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
INPUT_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=10)



def _leased_qos():
    """Reliable, depth 10, with the liveliness lease above: a killed publisher stops counting within it."""
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10,
                      durability=DurabilityPolicy.VOLATILE, liveliness=LivelinessPolicy.AUTOMATIC,
                      liveliness_lease_duration=Duration(seconds=COMMAND_LIVELINESS_LEASE))


# Depth 10, not 1: the driver checks the sender of every message, so a stranger's command is
# refused and named even when the followed publisher's next command arrives before the driver
# took it (each accepted command replaces the last).
COMMAND_QOS = _leased_qos()
# reference: published and subscribed with the same lease, so a killed reference node stops
# counting as a live publisher within it. The controllers count live publishers and hold while
# there is more than one; only a subscription that requests a lease gets liveliness events, so
# they subscribe with this profile too (a publisher without the lease never delivers to them).
REFERENCE_QOS = _leased_qos()

def publisher_endpoints(node, topic: str) -> dict[str, str]:
    """{sender id: fully qualified node name} of the publishers of `topic` in `node`'s ROS graph,
    one entry per endpoint (two processes under one node name are two entries)."""
    return {endpoint_id(info.endpoint_gid): f"{info.node_namespace.rstrip('/')}/{info.node_name}"
            for info in node.get_publishers_info_by_topic(topic)}


def create_command_publisher(node, msg_type):
    """A motor_command publisher of `node` and its sender id, to be put in every header.frame_id.

    A node's own new endpoint enters its graph cache when it is created, so it is the one endpoint
    that was not there just before."""
    topic = node.resolve_topic_name(MOTOR_COMMAND)
    before = set(publisher_endpoints(node, topic))
    publisher = node.create_publisher(msg_type, MOTOR_COMMAND, COMMAND_QOS)
    own = f"{node.get_namespace().rstrip('/')}/{node.get_name()}"
    new = [sender for sender, name in publisher_endpoints(node, topic).items() if sender not in before and name == own]
    if len(new) != 1:
        node.destroy_publisher(publisher)
        raise RuntimeError(f"could not identify the new {topic} publisher of {own} in the graph ({len(new)} found)")
    return publisher, new[0]
