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
