"""benchmarks/fault_reactions.py: the figures the fault tests record become one row per reaction."""

from benchmarks.fault_reactions import ROWS, main, table
from tdcr_testing.figures import FIGURES_ENV, read_figures, report_figures


def _recorded(tmp_path, monkeypatch, runs):
    monkeypatch.setenv(FIGURES_ENV, str(tmp_path / "figures.jsonl"))
    for k in range(runs):
        report_figures("driver killed", {"driver_killed.zero_ms": 40.0 + k, "driver_killed.status_ms": 90.4})
        report_figures("second controller", {"second_controller.refused_s": 5.44})
    return read_figures(tmp_path / "figures.jsonl")


def test_each_reaction_shows_its_range_over_the_runs_and_a_dash_where_nothing_was_recorded(tmp_path, monkeypatch,
                                                                                          capsys):
    values = _recorded(tmp_path, monkeypatch, runs=3)
    assert "driver killed" in capsys.readouterr().out  # printed too, for pytest -s
    assert values["driver_killed.zero_ms"] == [40.0, 41.0, 42.0]  # in the order recorded
    lines = table(values).splitlines()
    assert len(lines) == 2 + len(ROWS)
    rows = {line.split(" | ")[0].lstrip("| "): line for line in lines[2:]}
    assert rows["driver killed"].endswith("| 40-42 / 90 ms | 3 / 3 |")
    assert rows["second controller"].endswith("| 5.4 s | 3 |")
    assert rows["mocap bridge killed"].endswith("| - ms | 0 |")


def test_a_doc_without_the_markers_or_no_runs_is_refused_before_any_test_runs(tmp_path, capsys):
    doc = tmp_path / "faults.md"
    doc.write_text("# Faults\n")
    assert main(["--doc", str(doc), "--log", str(tmp_path / "log")]) == 1
    assert f"{doc}: no <!-- fault_reactions:begin -->" in capsys.readouterr().err
    assert main(["--runs", "0", "--log", str(tmp_path / "log")]) == 1
    assert "--runs must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "log").exists() and doc.read_text() == "# Faults\n"
