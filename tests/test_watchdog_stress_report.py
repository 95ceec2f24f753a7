"""benchmarks/watchdog_stress.py --report: every figure of the run, with the command and the machine."""

import json

from benchmarks.watchdog_stress import write_report


def test_the_report_holds_every_figure_but_the_log_directory(tmp_path):
    figures = {"graph": "sim_jacobian", "ticks": 1533, "command_age_p99_ms": 205.04321, "watchdog_trips_ms": [101, 385],
               "tick_stalls_ms": [(405, 49)], "graph_query_ms": {"p50": 0.20160249914, "max": 61.0},
               "log_dir": "/tmp/x"}
    report = write_report(figures, tmp_path / "stress", "python -m benchmarks.watchdog_stress", "a CPU, 2 cores")
    text = report.read_text()
    assert "`python -m benchmarks.watchdog_stress` on a CPU, 2 cores" in text
    assert "| ticks | 1533 |" in text and "| command_age_p99_ms | 205 |" in text
    assert "| watchdog_trips_ms | [101, 385] |" in text and "/tmp/x" not in text
    assert "| graph_query_ms | {p50: 0.2016, max: 61} |" in text and "| tick_stalls_ms | [[405, 49]] |" in text
    assert json.loads((tmp_path / "stress" / "figures.json").read_text())["tick_stalls_ms"] == [[405, 49]]
