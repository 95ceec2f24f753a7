"""The noise-floor command on a tiny campaign: it reproduces each bag, orders the three
predictions, and refuses bags their plan does not reproduce, naming them."""

import json
import shutil

import pytest

from tdcr_training import campaign, noise_floor

TINY = campaign.Scale(steps=200, path_duration=(20.0, 20.0), days=2, max_duration=2.0)


@pytest.fixture(scope="module")
def tiny_bags(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags")
    campaign.run_campaign(out, TINY, seed=3, workers=1, progress=False)
    return out


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_the_floor_lies_below_the_residual_floor_below_no_motion(tiny_bags, tmp_path):
    assert noise_floor.main(["--data", str(tiny_bags), "--out", str(tmp_path), "--workers", "1", "--no-progress"]) == 0
    figures = json.loads((tmp_path / "results.json").read_text())
    assert set(figures) == set(noise_floor.SPLITS)
    for row in figures.values():
        assert row["episodes"] == 1 and row["pairs"] > 50
        assert row["floor"]["position"] < row["residual_floor"]["position"] < row["no_motion"]["position"]
        # 0.2 mm per axis: about 0.25 mm as a distance once the bridge interpolates between frames.
        assert 0.15e-3 < row["floor"]["position"] < 0.35e-3
        assert row["floor"]["rotation"] < row["residual_floor"]["rotation"]
    report = (tmp_path / "report.md").read_text()
    assert "| test | 1 |" in report and "the floor (c_{t+1})" in report


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_bag_its_plan_does_not_reproduce_is_refused_by_name(tiny_bags, tmp_path, capsys):
    changed = tmp_path / "bags"
    shutil.copytree(tiny_bags, changed, ignore=shutil.ignore_patterns("dataset_cache"))
    manifest = json.loads((changed / "manifest.json").read_text())
    date = next(e for e in manifest["episodes"] if e["split"] == "date")
    date["seed"] += 1  # another mocap noise stream: not the episode the bag recorded
    (changed / "manifest.json").write_text(json.dumps(manifest))
    assert noise_floor.main(["--data", str(changed), "--out", str(tmp_path / "out"), "--splits", "date",
                             "--workers", "1", "--no-progress"]) == 1
    error = capsys.readouterr().err.strip()
    assert error.startswith(f"noise_floor: {date['bag']}: the rerun of its plan") and "\n" not in error
    assert not (tmp_path / "out").exists()

    (changed / "manifest.json").unlink()
    assert noise_floor.main(["--data", str(changed), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    assert "manifest.json: no campaign manifest" in capsys.readouterr().err
