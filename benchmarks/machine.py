"""The machine a benchmark ran on, for the figures it prints and the reports it writes."""

import os
import platform
import sys
import time
from pathlib import Path

WAKE_UP_ROUNDS = 200


def cpu_name():
    """The CPU's model name as Linux reports it, or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "this CPU"


def wake_up_latency(rounds=WAKE_UP_ROUNDS):
    """(p50, p99) [us] of a round trip to a sleeping process and back over pipes, each round after
    2 ms of sleep, as a graph's nodes wake for each message. Virtual machines differ here by
    several times where their compute speed is alike, and every hop of the loop pays it."""
    from_parent, to_child = os.pipe()  # (read end, write end)
    from_child, to_parent = os.pipe()
    pid = os.fork()
    if pid == 0:  # only system calls in the child: safe after a fork of a threaded process
        for _ in range(rounds):
            os.read(from_parent, 1)
            os.write(to_parent, b"x")
        os._exit(0)
    times = []
    for _ in range(rounds):
        time.sleep(0.002)
        start = time.perf_counter()
        os.write(to_child, b"x")
        os.read(from_child, 1)
        times.append((time.perf_counter() - start) * 1e6)
    os.waitpid(pid, 0)
    for fd in (to_child, from_parent, from_child, to_parent):
        os.close(fd)
    times.sort()
    return times[len(times) // 2], times[int(0.99 * (len(times) - 1))]


def describe():
    """One line: the CPU, its cores, the load average of the last minute (other jobs show in it)
    and the cross-process wake-up latency (wake_up_latency)."""
    p50, p99 = wake_up_latency()
    return (f"{cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}, "
            f"wake-up round trip p50 {p50:.0f} us / p99 {p99:.0f} us")


def command_line(module, argv=None):
    """The command that ran benchmark `module` with `argv` (default: this process's arguments), as a
    report quotes it."""
    return " ".join([f"python -m {module}", *(sys.argv[1:] if argv is None else argv)])
