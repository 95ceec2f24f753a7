"""The tracking evaluation: in-process episodes of the real cores, tables, plots and the CSV path."""

import json

import numpy as np
import pytest

from tdcr_core.trajectories import make_trajectory
from tdcr_testing.tiny_model import WATCH_OFF, tiny_model_dir
from tdcr_training import evaluate_tracking
from tdcr_training.evaluate_tracking import main, payload_table, plan, speed_table


def test_plan_covers_both_studies_without_repeating_episodes():
    specs = plan(["neural", "hybrid"], ["O", "T"], [1.0, 2.5], [0.0, 0.1])
    speed = [s for s in specs if s.study == "speed"]
    payload = [s for s in specs if s.study == "payload"]
    assert len(speed) == 2 * 2 * 2
    # the 0 g payload row at 1.0x is the speed study's episode
    assert len(payload) == 2 * 1 * 2 and {s.payload for s in payload} == {0.1}
    assert len({(s.controller, s.trajectory, s.speed, s.payload) for s in specs}) == len(specs)
    csv = plan(["hybrid"], ["O"], [1.0], [0.0, 0.05, 0.1], csv="path.csv")
    assert [(s.study, s.payload) for s in csv] == [("csv", 0.0), ("csv", 0.05), ("csv", 0.1)]


def test_tables_average_over_shapes_and_mark_divergence():
    rows = [
        {"study": "speed", "controller": "hybrid", "trajectory": "O", "speed": 1.0, "payload": 0.0, "status": "ok",
         "position_mean_mm": 4.0, "rotation_mean_deg": 10.0, "oscillation_rms_mm": 0.2, "oscillation_hz": 1.5,
         "position_max_mm": 8.0},
        {"study": "speed", "controller": "hybrid", "trajectory": "T", "speed": 1.0, "payload": 0.0, "status": "ok",
         "position_mean_mm": 6.0, "rotation_mean_deg": 20.0, "oscillation_rms_mm": 0.4, "oscillation_hz": 1.7,
         "position_max_mm": 9.0},
        {"study": "payload", "controller": "hybrid", "trajectory": "O", "speed": 1.0, "payload": 0.1,
         "status": "diverged"},
    ]
    table = speed_table(rows, ["hybrid"], [1.0])
    assert "| 1.0x | 5.00 / 15.00° |" in table
    payloads = payload_table(rows, ["hybrid"], [0.0, 0.1])
    assert "| 0 g | hybrid | 5.00 / 15.00° | 0.30 | 1.60 | 9.0 |" in payloads
    assert "| 100 g | hybrid | diverged (1/1) |" in payloads


@pytest.mark.timeout(300)
def test_csv_trajectory_with_a_payload_writes_a_report(tmp_path, tmp_path_factory):
    model_dir = tiny_model_dir(tmp_path_factory)
    path = make_trajectory("line", speed=2.5)
    csv = tmp_path / "short_line.csv"
    # the path part only (the evaluation adds its own approach from the straight pose)
    times = np.arange(0.0, path.duration - path.tracking_start, 0.02)
    with open(csv, "w") as f:
        f.write("t,x,y,z,rx,ry,rz\n")
        for t, pose in zip(times, path.sample(path.tracking_start + times)):
            f.write(",".join(f"{v:.9g}" for v in [t, *pose]) + "\n")
    out = tmp_path / "report"
    assert main(["--model", str(model_dir), "--out", str(out), "--controllers", "neural", "hybrid",
                 "--csv", str(csv), "--payloads", "0.05", "--no-progress",
                 "--mismatch-limit", str(WATCH_OFF["mismatch_limit"])]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert {(r["controller"], r["payload"]) for r in rows} == {("neural", 0.05), ("hybrid", 0.05)}
    for row in rows:
        assert row["status"] == "ok"
        assert np.isfinite(row["position_mean_mm"]) and np.isfinite(row["oscillation_rms_mm"])
        assert len(row["tip_xy"]) == len(row["reference_xy"]) > 50
    hybrid = [r for r in rows if r["controller"] == "hybrid"][0]
    assert hybrid["position_mean_mm"] < 20.0, "the hybrid baseline tracks a slow line"
    report = (out / "report.md").read_text()
    assert "short_line.csv" in report and "| 50 g | neural |" in report
    assert "the model watch OFF" in report, "a report run with the watch off says so"
    assert (out / "xy_csv.png").stat().st_size > 10_000


def test_bad_inputs_are_refused_before_any_episode(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y\n0,1,2\n")
    assert main(["--controllers", "hybrid", "--csv", str(bad), "--out", str(tmp_path / "o")]) == 1
    assert "header must name the columns" in capsys.readouterr().err
    assert main(["--controllers", "hybrid", "--set", "friction.nonsense=1", "--out", str(tmp_path / "o")]) == 1
    assert "has no parameter friction.nonsense" in capsys.readouterr().err
    assert main(["--controllers", "hybrid", "--plant-config", str(bad), "--out", str(tmp_path / "o")]) == 1
    assert str(bad) in capsys.readouterr().err
    assert main(["--controllers", "neural", "--model", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    assert "not a model directory" in capsys.readouterr().err
    assert evaluate_tracking.CONTROLLERS == ("neural", "feedforward", "feedback", "hybrid")


def test_time_scaled_plays_the_path_faster_and_keeps_the_approach():
    trajectory = make_trajectory("line", speed=1.0)
    start, path = trajectory.tracking_start, trajectory.duration - trajectory.tracking_start
    fast = evaluate_tracking.time_scaled(trajectory, 2.5)
    assert fast.tracking_start == start
    assert np.isclose(fast.duration - start, path / 2.5)
    approach = np.linspace(0.0, start, 20)
    assert np.allclose(fast.sample(approach), trajectory.sample(approach))
    along = np.linspace(0.0, path, 30)
    assert np.allclose(fast.sample(start + along / 2.5), trajectory.sample(start + along), atol=1e-9)
    csv = plan(["hybrid"], ["O"], [1.0, 2.5], [0.0], csv="path.csv")
    assert [(s.study, s.speed) for s in csv] == [("csv", 1.0), ("csv", 2.5)]


@pytest.mark.timeout(300)
def test_csv_speeds_and_a_plant_variant_reach_the_episodes(tmp_path):
    path = make_trajectory("line", speed=2.5)
    csv = tmp_path / "line.csv"
    path.to_csv(csv)
    out = tmp_path / "report"
    assert main(["--controllers", "hybrid", "--out", str(out), "--csv", str(csv), "--payloads", "0",
                 "--speeds", "1", "2", "--set", "friction.base=0.0", "--no-progress"]) == 0
    rows = {r["speed"]: r for r in json.loads((out / "results.json").read_text())}
    assert set(rows) == {1.0, 2.0} and all(r["status"] == "ok" for r in rows.values())
    # the path at 2x takes half the ticks of the path at 1x (both end with the same 1 s hold, 50 ticks)
    path_ticks = {speed: len(row["tip_xy"]) - 50 for speed, row in rows.items()}
    assert abs(2 * path_ticks[2.0] - path_ticks[1.0]) <= 4
    report = (out / "report.md").read_text()
    assert "`friction.base=0.0`" in report and "### 2x" in report
    assert (out / "xy_csv_2x.png").is_file()


def test_tables_show_mean_and_std_over_seeds():
    from tdcr_training.evaluate_tracking import speed_table

    rows = [{"study": "speed", "controller": "hybrid", "speed": 1.0, "payload": 0.0, "status": "ok", "seed": seed,
             "trajectory": shape, "position_mean_mm": p, "rotation_mean_deg": 0.5}
            for seed, shape, p in ((0, "O", 1.0), (0, "R", 3.0), (1, "O", 3.0), (1, "R", 5.0))]
    # per-seed means over the shapes are 2 and 4 mm
    assert "| 1.0x | 3.00 ± 1.41 / 0.50 ± 0.00° |" in speed_table(rows, ["hybrid"], [1.0])
    assert "| 1.0x | 2.00 / 0.50° |" in speed_table(rows[:2], ["hybrid"], [1.0])


def test_the_speed_study_comes_with_its_chart_and_paths(tmp_path):
    from tdcr_training.evaluate_tracking import write_report

    path = [[0.01 * np.cos(a), 0.01 * np.sin(a)] for a in np.linspace(0, 6.28, 50)]
    rows = [{"study": "speed", "controller": controller, "trajectory": shape, "speed": speed, "payload": 0.0,
             "day": 0, "seed": seed, "status": "stopped" if (controller, speed) == ("neural", 2.5) else "ok",
             "fault": "a test fault", "position_mean_mm": 1.0 + speed + seed, "rotation_mean_deg": 0.5,
             "position_max_mm": 4.0, "reference_xy": path, "tip_xy": path, "wall_time": 1.0}
            for controller in ("neural", "hybrid") for shape in ("O", "T") for speed in (1.0, 2.5) for seed in (0, 1)]
    report = write_report(rows, tmp_path, ["neural", "hybrid"], ["O", "T"], [1.0, 2.5], [0.0], None, seed="0 1")
    text = report.read_text()
    assert "![speeds.png](speeds.png)" in text and "![xy_speeds.png](xy_speeds.png)" in text
    assert "| 2.5x | stopped (4/4) | 4.00 ± 0.71 / 0.50 ± 0.00° |" in text
    assert (tmp_path / "speeds.png").stat().st_size > 10_000 and (tmp_path / "xy_speeds.png").stat().st_size > 10_000
