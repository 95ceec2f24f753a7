"""How fast the graph reacts to each injected fault (prints figures; never run in CI).

    python -m benchmarks.fault_reactions                       # tests/test_faults_graph.py 3 times
    python -m benchmarks.fault_reactions --runs 4 --doc docs/faults.md   # its table of the reactions

Runs the fault graph tests (tests/test_faults_graph.py: real nodes on the simulated robot, each
fault injected as the test does it) `--runs` times in one pytest process, with the tests'
figures recorded (tdcr_testing.figures), and prints per reaction the range over the runs. The
tests' assertions hold whatever the figures are; a failing test fails this command, and nothing
is written. With --doc the table goes between the `fault_reactions` markers of that file, with
the machine and its load average at the start.
"""

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from benchmarks.machine import command_line, describe
from tdcr_core.doc_markers import check_marked, write_marked
from tdcr_testing.figures import FIGURES_ENV, read_figures

TESTS = "tests/test_faults_graph.py"
DOC_MARKERS = "fault_reactions"
# (fault, reaction, figures recorded by the tests, their unit, format); one row each.
ROWS = (
    ("controller killed", "last motor_command received -> the driver's tick that applies zero (tick stamp "
     "less the receive time) / the status's own command_age", ("controller_killed.tick_ms",
                                                              "controller_killed.status_ms"), "ms", ".0f"),
    ("controller killed, liveliness", "kill -> DriverStatus `live_publishers` 0 (lease 1 s)",
     ("controller_killed.lease_ms",), "ms", ".0f"),
    ("mocap stream stopped", "stream cut -> the controller's first zero command received by an observer",
     ("mocap_stream_stopped.zero_ms",), "ms", ".0f"),
    ("mocap bridge killed", "kill -> first zero command", ("mocap_bridge_killed.zero_ms",), "ms", ".0f"),
    ("driver killed", "kill -> the controller's first zero command of its own (answering no tick) / the "
     "`motor_state stale` status (its stamp)",
     ("driver_killed.zero_ms", "driver_killed.status_ms"), "ms", ".0f"),
    ("second controller", "its process start -> the driver refuses (nearly all of it is the process start-up)",
     ("second_controller.refused_s",), "s", ".1f"),
    ("second publisher, 10x u_max, controller disabled", "peak motor velocity within 0.5 s of the first rogue "
     "message (the rogue commands 12.57 mm/s)", ("second_publisher.disabled_peak_mm_s",), "mm/s", ".2f"),
    ("second publisher, 10x u_max, controller enabled", "peak motor velocity within 0.5 s of the first rogue "
     "message / the controller's own peak command", ("second_publisher.enabled_peak_mm_s",
                                                     "second_publisher.enabled_own_peak_mm_s"), "mm/s", ".2f"),
    ("tip poses 30 ms late", "share of ticks answered with motion (pose_timeout 0.1 s)",
     ("tip_pose.moving_share.late_30_ms",), "", ".2f"),
    ("tip poses later than pose_timeout", "share of ticks answered with motion",
     ("tip_pose.moving_share.too_late",), "", ".2f"),
    ("tip poses out of order", "share of ticks answered with motion (the first tick of each swapped pair "
     "gets zero)", ("tip_pose.moving_share.out_of_order",), "", ".2f"),
    ("old / far-future decoy poses outside the workspace", "share of ticks answered with motion",
     ("tip_pose.moving_share.old_decoys", "tip_pose.moving_share.future_decoys"), "", ".2f"),
)


def collect(runs, log):
    """Run the fault tests `runs` times; {figure name: [values]}. RuntimeError if a test failed."""
    with tempfile.TemporaryDirectory() as tmp:
        figures = Path(tmp) / "figures.jsonl"
        env = {**os.environ, FIGURES_ENV: str(figures)}
        command = [sys.executable, "-m", "pytest", TESTS, "-q", "-s", "--count", str(runs)]
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as out:
            rc = subprocess.call(command, env=env, stdout=out, stderr=subprocess.STDOUT)
        if rc != 0:
            raise RuntimeError(f"{' '.join(command[1:])} failed (exit {rc}); its output is in {log}")
        return read_figures(figures)


def _range(values, fmt):
    low, high = min(values), max(values)
    return f"{low:{fmt}}" if f"{low:{fmt}}" == f"{high:{fmt}}" else f"{low:{fmt}}-{high:{fmt}}"


def table(values):
    """The markdown table: one row per reaction, the range of each figure over the runs."""
    lines = ["| fault | reaction | measured | samples |", "|---|---|---|---|"]
    for fault, reaction, names, unit, fmt in ROWS:
        found = [values.get(name, []) for name in names]
        measured = " / ".join(_range(v, fmt) if v else "-" for v in found)
        lines.append(f"| {fault} | {reaction} | {measured}{' ' + unit if unit else ''} | "
                     f"{' / '.join(str(len(v)) for v in found)} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=3, help="how many times each fault test runs")
    parser.add_argument("--doc", type=Path, default=None, help="write the table between its markers there")
    parser.add_argument("--log", type=Path, default=Path("runs/fault_reactions.log"), help="pytest's output")
    args = parser.parse_args(argv)
    try:
        if args.runs < 1:
            raise ValueError(f"--runs must be >= 1, got {args.runs}")
        if args.doc:
            check_marked(args.doc, [DOC_MARKERS])
    except (ValueError, OSError) as error:
        print(f"fault_reactions: {error}", file=sys.stderr)
        return 1
    machine = describe()  # the load average before the run
    print(f"{TESTS} x {args.runs} on {machine}; pytest output in {args.log}", flush=True)
    try:
        values = collect(args.runs, args.log)
    except RuntimeError as error:
        print(f"fault_reactions: {error}", file=sys.stderr)
        return 1
    text = table(values)
    print(text)
    if args.doc:
        write_marked(args.doc, DOC_MARKERS, text + f"\n\n`{command_line('benchmarks.fault_reactions', argv)}` "
                     f"({args.runs} runs of each test) on {machine} at the start.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
