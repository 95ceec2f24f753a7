"""The policy sweep: its sweeps file, the row figures it takes from evaluate_tracking's results, its table."""

import json

import pytest
import yaml

from tdcr_training import policy_sweep
from tdcr_training.train_policy import load_config


def shipped_sweeps():
    return yaml.safe_load(policy_sweep.SWEEPS.read_text())


@pytest.mark.parametrize("name", sorted(shipped_sweeps()))
def test_every_row_of_the_shipped_sweeps_is_a_valid_policy_config(name):
    sweep = policy_sweep.load_sweep(policy_sweep.SWEEPS, name)
    directories = [policy_sweep.row_dir_name(row) for row in sweep["rows"]]
    assert len(set(directories)) == len(directories)  # no row measured twice under two labels
    for row in sweep["rows"]:
        config = load_config("cpu", policy_sweep.overrides(row))
        assert config["train"]["seed"] == row["seed"]


def test_rows_with_the_same_overrides_share_one_run_across_sweeps():
    raw = shipped_sweeps()
    sweeps = {name: policy_sweep.load_sweep(policy_sweep.SWEEPS, name) for name in raw}
    # each sweep has the row of its preset (the sweep's shared settings alone) with seed 0
    preset = {name: [row for row in sweep["rows"] if row["set"] == raw[name].get("set", []) and row["seed"] == 0]
              for name, sweep in sweeps.items()}
    assert all(len(rows) == 1 for rows in preset.values()), preset
    assert {policy_sweep.row_dir_name(rows[0]) for rows in preset.values()} == {
        "train.seed=0", "loss.rotation_tolerance=2.6179939e-3_train.seed=0"}
    assert policy_sweep.row_dir_name({"set": ["train.reference_mix={recorded: 0.3, held: 0.2}"], "seed": 1}) == \
        "train.reference_mix=-recorded-0.3-held-0.2-_train.seed=1"


def results(stopped_at_50g=2):
    """evaluate_tracking rows of the neural controller: 5 shapes at three speeds, 50 and 100 g at 1.0x."""
    rows = []
    for k, shape in enumerate("R O B T line".split()):
        for speed, error in ((1.0, 2.0), (1.7, 3.0), (2.5, 4.0)):
            rows.append({"study": "speed", "speed": speed, "payload": 0.0, "trajectory": shape, "seed": 0,
                         "status": "ok", "position_mean_mm": error + 0.1 * k, "rotation_mean_deg": 0.5,
                         "oscillation_rms_mm": 1.0 + 0.1 * k})
        for payload in (0.05, 0.1):
            stopped = payload == 0.1 or k < stopped_at_50g
            rows.append({"study": "payload", "speed": 1.0, "payload": payload, "trajectory": shape, "seed": 0,
                         "status": "stopped" if stopped else "ok", "position_mean_mm": 9.0,
                         "rotation_mean_deg": 1.0, "oscillation_rms_mm": 5.0})
    return rows


def test_a_sweeps_own_settings_go_before_every_rows(tmp_path):
    path = tmp_path / "sweeps.yaml"
    path.write_text("s:\n  column: c\n  set: [loss.discount=0.9]\n  rows:\n"
                    "    - {label: a, seed: 0, set: []}\n    - {label: b, seed: 1, set: [loss.discount=0.95]}\n")
    rows = policy_sweep.load_sweep(path, "s")["rows"]
    assert [row["set"] for row in rows] == [["loss.discount=0.9"], ["loss.discount=0.9", "loss.discount=0.95"]]
    assert load_config("cpu", policy_sweep.overrides(rows[1]))["loss"]["discount"] == 0.95  # the row's wins
    path.write_text("s:\n  column: c\n  base: []\n  rows:\n    - {label: a, seed: 0, set: []}\n")
    with pytest.raises(ValueError, match="s may have only column, set"):
        policy_sweep.load_sweep(path, "s")


def test_row_figures_are_the_speed_cells_and_per_payload_the_oscillation_and_the_stops():
    figures = policy_sweep.row_figures(results())
    assert figures["speeds"] == {"1.0": "2.20 / 0.50°", "1.7": "3.20 / 0.50°", "2.5": "4.20 / 0.50°"}
    # 1.0x only, over the episodes that ran to the end
    assert figures["oscillation_rms_mm"] == {"0 g": pytest.approx(1.2), "50 g": 5.0, "100 g": None}
    assert figures["stopped"] == {"0 g": [0, 5], "50 g": [2, 5], "100 g": [5, 5]}


def test_the_table_follows_the_sweep_and_names_the_rows_not_run(tmp_path):
    sweep = {"column": "delay", "rows": [{"label": "1", "seed": 0, "set": []},
                                         {"label": "5", "seed": 0, "set": ["actuation.max_delay=5"]}]}
    done = {**sweep["rows"][0], "directory": "train.seed=0", **policy_sweep.row_figures(results()),
            "held_target_mm": 0.42, "held_target_deg": 0.057}
    text = policy_sweep.table(sweep, [done])
    lines = text.splitlines()
    assert lines[0] == ("| delay | training seed | 1.0x | 1.7x | 2.5x | RMS above 1 Hz at 0 g [mm] | "
                        "stopped at 50 g (of 5) | stopped at 100 g (of 5) | RMS above 1 Hz at 100 g, the episodes "
                        "that ran [mm] | held target |")
    assert lines[1] == "|---" * 10 + "|"
    assert lines[2] == "| 1 | 0 | 2.20 / 0.50° | 3.20 / 0.50° | 4.20 / 0.50° | 1.20 | 2 | 5 | - | 0.42 / 0.06° |"
    assert lines[-1] == "Not run yet: 5 (seed 0)."


def test_table_only_writes_the_doc_from_the_results_and_what_the_runs_measured(tmp_path, capsys):
    sweeps = tmp_path / "sweeps.yaml"
    sweeps.write_text(yaml.safe_dump({"delay": {"column": "delay", "rows": [{"label": "1", "seed": 0, "set": []}]}}))
    stored = tmp_path / "results" / "delay.json"
    stored.parent.mkdir()
    stored.write_text(json.dumps([{"label": "1", "seed": 0, "set": [], "directory": "train.seed=0",
                                   **policy_sweep.row_figures(results()), "held_target_mm": 0.4,
                                   "held_target_deg": 0.1}]))
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- sweep:delay:begin -->\n<!-- sweep:delay:end -->\n")
    command = ["delay", "--sweeps-file", str(sweeps), "--results", str(stored.parent), "--out", str(tmp_path / "runs"),
               "--doc", str(doc), "--table-only"]
    assert policy_sweep.main(command) == 0
    assert "| 1 | 0 | 2.20 / 0.50° | 3.20 / 0.50° | 4.20 / 0.50° | 1.20 | 2 | 5 |" in doc.read_text()

    # A run in --out: its figures are taken anew from its evaluation, and stored.
    run = tmp_path / "runs" / "train.seed=0"
    (run / "tracking").mkdir(parents=True)
    (run / "tracking" / "results.json").write_text(json.dumps(results(stopped_at_50g=4)))
    (run / policy_sweep.ROW_FILE).write_text(json.dumps({"label": "1", "seed": 0, "set": [],
                                                         "directory": "train.seed=0", "held_target_mm": 0.3,
                                                         "held_target_deg": 0.1}))
    assert policy_sweep.main(command) == 0
    assert "| 1 | 0 | 2.20 / 0.50° | 3.20 / 0.50° | 4.20 / 0.50° | 1.20 | 4 | 5 | - | 0.30 / 0.10° |" in doc.read_text()
    assert json.loads(stored.read_text())[0]["stopped"]["50 g"] == [4, 5]
    capsys.readouterr()
    assert policy_sweep.main(["nope", "--sweeps-file", str(sweeps), "--table-only"]) == 1
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "no sweep 'nope'" in error and str(sweeps) in error
