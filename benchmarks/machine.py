"""The machine a benchmark ran on, for the figures it prints and the reports it writes."""

import os
import platform
import sys
from pathlib import Path


def cpu_name():
    """The CPU's model name as Linux reports it, or the platform's processor string."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "this CPU"


def describe():
    """One line: the CPU, its cores and the load average of the last minute (other jobs show in it)."""
    return f"{cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}"


def command_line(module, argv=None):
    """The command that ran benchmark `module` with `argv` (default: this process's arguments), as a
    report quotes it."""
    return " ".join([f"python -m {module}", *(sys.argv[1:] if argv is None else argv)])
