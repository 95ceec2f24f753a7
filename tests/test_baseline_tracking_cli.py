"""benchmarks/baseline_tracking.py takes CSV trajectories and a plant variant, and refuses bad ones in one line."""

import pytest

from benchmarks.baseline_tracking import main
from tdcr_core.trajectories import make_trajectory


@pytest.mark.timeout(120)
def test_a_csv_shape_on_a_plant_variant_runs(tmp_path, capsys):
    csv = tmp_path / "fast_line.csv"
    make_trajectory("line", speed=2.5).to_csv(csv)
    assert main(["--shapes", str(csv), "--modes", "hybrid", "--payloads", "0", "--set", "friction.base=0.1"]) == 0
    out = capsys.readouterr().out
    assert "friction.base=0.1" in out and "fast_line" in out and "diverged" not in out


@pytest.mark.parametrize("argv, message", [
    (["--shapes", "missing.csv"], "missing.csv does not exist"),
    (["--shapes", "Q"], "neither a test shape"),
    (["--set", "friction"], "expected SECTION.KEY=VALUE"),
    (["--plant-config", "missing.yaml"], "missing.yaml: no such file"),
])
def test_bad_options_give_one_line_and_a_non_zero_exit(argv, message, capsys):
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_the_doc_tables_show_every_case_and_name_the_diverged(tmp_path):
    from benchmarks import baseline_tracking as bt

    cases = {case for needed, _ in bt.DOC_TABLES.values() for case in needed}
    row = {"position_mean": 2.5, "position_max": 123.4, "rotation_mean": 0.5, "oscillation_rms": 0.72,
           "oscillation_hz": 1.62}
    diverged = bt.Case("hybrid", "B", 0.1)
    results = {case: None if case == diverged else row for case in cases}
    tuning = bt.tuning_table(results).splitlines()
    assert len(tuning) == 2 + len(bt.TUNING)
    shipped = [line for line in tuning if line.startswith("| 4 | 1 | 0.057 |")]
    assert shipped == ["| 4 | 1 | 0.057 | **2.50 mm / 0.50 deg** | 0.72 @ 1.6 | 1 of 5 diverged | - |"]
    assert "| 3 | 1 | 0.057 | 2.50 mm / 0.50 deg | 0.72 @ 1.6 | 2.50 mm / 0.50 deg | 123 |" in tuning
    payloads = bt.payload_table(results)
    assert "| 100 g | hybrid | 2.50 / 123, 0.50 deg | 2.50 / 123, 0.50 deg | diverged |" in payloads
    assert "**1 of 5 diverged** |" in payloads
    assert "| 100 g | hybrid | 0.72 @ 1.6 | 0.72 @ 1.6 | diverged |" in bt.oscillation_table(results)
    assert bt.speed_table(results).splitlines()[-1].startswith("| 2.5x (58 mm/s) | 2.50 mm / 0.50 deg |")

    doc = tmp_path / "baselines.md"
    doc.write_text("intro\n<!-- baselines:tuning:begin -->\nold\n<!-- baselines:tuning:end -->\n")
    assert bt.main(["--doc", str(doc), "--shapes", "Q"]) == 1, "a bad option is refused before any episode"
    assert bt.main(["--doc", str(tmp_path / "missing.md")]) == 1
    assert bt.main(["--doc", str(doc)]) == 1, "a doc without every table's markers is refused before any episode"
    assert "old" in doc.read_text()
