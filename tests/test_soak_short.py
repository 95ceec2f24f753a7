"""A short soak of the simulated graph (benchmarks/soak.py) that checks what must hold at any
speed: no command that is non-finite or out of limits, no node died, commands keep flowing.

TDCR_SOAK_SECONDS sets the duration (default 60 s). The timing figures are printed, not asserted.
"""

import os

import pytest

from benchmarks.soak import report, run_soak, write_report

pytestmark = [pytest.mark.ros, pytest.mark.slow]
DURATION = float(os.environ.get("TDCR_SOAK_SECONDS", "60"))


@pytest.mark.timeout(DURATION + 240)
def test_soak_keeps_the_invariants(ros_env, tmp_path):
    figures = run_soak("sim_jacobian", DURATION, env=ros_env, log_dir=tmp_path / "logs", progress=lambda _: None)
    print("\n" + report(figures))
    assert figures["bad_commands"] == 0
    assert not figures["dead_nodes"]
    assert figures["ticks"] > 0.5 * 50 * (DURATION - 10)
    assert figures["moving_commands"] > 0.5 * figures["ticks"]
    assert figures["longest_command_gap_s"] < 1.0
    assert figures["driver_stop_reasons"].get("running", 0) > 0
    written = write_report(figures, tmp_path / "report", "python -m benchmarks.soak", "this machine").read_text()
    assert f"| {figures['ticks']} ({figures['skipped_ticks']}) | {figures['unanswered_ticks']} |" in written
    assert "| tick -> motor_command |" in written and "| driver_sim |" in written
    assert (tmp_path / "report" / "figures.json").stat().st_size > 100
    assert "![latency.png](latency.png)" in written and (tmp_path / "report" / "latency.png").stat().st_size > 10_000
