"""The one main of every node process: start, spin, stop, in the same order for every node.

    def main(args=None):
        return run_node("reference", ReferenceNode, args)

`run_node` initialises rclpy without its signal handler and installs its own for SIGINT and
SIGTERM: rclpy's handler shuts the context down from the signal, which races the executor
(taking a message can then raise RuntimeError) and leaves nothing to publish a last message on.
It builds the node; a bad parameter or a missing file (ValueError, FileNotFoundError) ends the
process with one line `<name>: <error>` on stderr and exit status 1, before any motor moved.
It spins the node until a signal or an external shutdown, then runs the node's final action
(the controllers publish a last zero command, the driver stops the motors, the recorder closes
its bag) while the context is still up, waits `linger` seconds so DDS delivers what that action
published, destroys the node and shuts rclpy down. It returns the process's exit status.

Every subscription the node has when it starts spinning takes, after each message, the messages
still waiting (`take_waiting_messages`): rclpy's EventsExecutor takes one message per arrival
that the middleware reported, and now and then it reports fewer than arrived, so a subscription
would otherwise keep a backlog and answer from old messages.

Before rclpy starts, `udp_only_transport` takes Fast DDS's shared-memory transport out of the
node's participant (config/fastdds_localhost_udp.xml says why): a node killed with kill -9 must
not stall the others.
"""

import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from tdcr_core.resources import config_path

START_ERRORS = (ValueError, FileNotFoundError)  # a bad parameter or file: the node refuses to start
SPIN_TIMEOUT = 0.05  # [s] how often the spin loop looks at the stop request


def udp_only_transport(environ=os.environ) -> None:
    """Configure `environ` (read when rclpy starts) so that rmw_fastrtps_cpp sends over UDP only.

    Localhost discovery (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, scripts/env.sh's default)
    becomes the same discovery from config/fastdds_localhost_udp.xml, as rmw_fastrtps always adds
    shared memory to its own localhost setup; any wider range keeps its discovery with UDPv4 as the
    only built-in transport. A Fast DDS profile file or static peers of the user's own, or another
    RMW, are left as they are."""
    if environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return
    if "FASTRTPS_DEFAULT_PROFILES_FILE" in environ:
        return
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    elif not environ.get("ROS_STATIC_PEERS"):
        environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
        environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(config_path("tdcr_core", "fastdds_localhost_udp.xml"))


def take_waiting_messages(subscription) -> None:
    """Have `subscription`'s callback (one that takes the message alone) also take, after its own
    message, every message still waiting, in order.

    rclpy's EventsExecutor takes as many messages as rmw_fastrtps reported arrivals, and now and
    then an arrival is not reported. On the 50 Hz graph the controller found five motor_states and
    five tip_poses waiting when it started to spin; in 4 of 9 start-ups without this it answered
    every tick three ticks late (58-68 ms) for its first 1.4 s, in none of 8 with it. The mocap
    bridge found a 120 Hz frame waiting every one to three seconds, which would otherwise have
    waited for the next frame's event. The events left over find nothing to take, which the
    executor skips.
    """
    callback, handle = subscription.callback, subscription.handle

    def take_all(msg):
        callback(msg)
        while True:
            with handle:
                taken = handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                return
            callback(taken[0])

    subscription.callback = take_all


def run_node(name: str, make_node: Callable[[], Node], args: list[str] | None = None, *,
             final_action: Callable[[Node], None] | None = None, linger: float = 0.0,
             start_errors: tuple[type[Exception], ...] = START_ERRORS,
             stop_errors: tuple[type[Exception], ...] = ()) -> int:
    """Run the node `make_node()` until SIGINT or SIGTERM; returns the exit status (0, or 1 on an error).

    Every node spins on rclpy's EventsExecutor: on the 50 Hz graph it takes about 30 % less CPU
    per tick than the SingleThreadedExecutor, whose wait set is rebuilt in Python at every spin
    (benchmarks/graph_cpu.py). Everything allocated while the node was built goes into the
    garbage collector's permanent generation, so that a collection during the loop does not walk
    it: what start-up allocated (rclpy, numpy, a MuJoCo plant, torch and a model) lives as long as
    the process, and a full collection over it stalls the node for one tick or several.
    final_action(node): runs once on the way out, also after an error, with the context still up
    unless it was shut down from outside. linger [s]: the wait after it. start_errors: what
    building the node may raise for bad input (one line, status 1). stop_errors: what the
    spin or the final action may raise to end the node (one line, status 1; e.g. a recording
    that cannot go on).
    """
    udp_only_transport()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    status = 0
    try:
        try:
            node = make_node()
        except start_errors as error:
            print(f"{name}: {error}", file=sys.stderr)
            return 1
        for subscription in node.subscriptions:
            take_waiting_messages(subscription)
        gc.collect()  # start-up's garbage goes now, not into the permanent generation
        gc.freeze()
        spinner = EventsExecutor(context=node.context)
        spinner.add_node(node)
        try:
            while not stop.is_set() and node.context.ok():
                spinner.spin_once(timeout_sec=SPIN_TIMEOUT)
        except ExternalShutdownException:
            pass
        except stop_errors as error:
            print(f"{name}: {error}", file=sys.stderr)
            status = 1
        finally:
            spinner.remove_node(node)
            try:
                if final_action is not None:
                    final_action(node)
                if linger > 0 and node.context.ok():
                    time.sleep(linger)
            except stop_errors as error:
                print(f"{name}: {error}", file=sys.stderr)
                status = 1
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status
