"""benchmarks/machine.py: the line that names the machine in every benchmark's report."""

from benchmarks.machine import describe, wake_up_latency


def test_the_wake_up_round_trip_is_measured_and_named_in_the_machine_line():
    p50, p99 = wake_up_latency(rounds=20)
    assert 0.0 < p50 <= p99 < 1e6  # [us] a round trip, not a sleep
    line = describe()
    assert " cores, load average " in line and "wake-up round trip p50 " in line and line.endswith(" us")
