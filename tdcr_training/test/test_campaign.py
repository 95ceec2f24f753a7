"""The data campaign: a tiny one end to end (2 workers -> bags -> dataset splits), plan and reproducibility."""

from dataclasses import replace

import numpy as np
import pytest

from tdcr_core import bags
from tdcr_core.trajectories import TEST_SHAPES
from tdcr_training import campaign, dataset

# Two days (day 1 held out), four 2-s episodes: one "T", one on day 1, two on day 0.
TINY = campaign.Scale(steps=200, path_duration=(20.0, 20.0), days=2, max_duration=2.0)


def quiet(*_):
    pass


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_tiny_campaign_builds_into_the_expected_splits(tmp_path):
    specs = campaign.plan(TINY, seed=3)
    assert [s.split for s in specs].count("traj") == 1 and [s.split for s in specs].count("date") == 1
    manifest = campaign.run_campaign(tmp_path, TINY, seed=3, workers=2, progress=False)
    assert manifest["totals"]["ok"] == len(specs) == 4, manifest["totals"]
    assert manifest["totals"]["steps"] == sum(s.steps for s in specs) == 4 * 101
    assert (tmp_path / "manifest.json").is_file()
    assert sorted(str(bag.relative_to(tmp_path)) for bag in bags.find_bags(tmp_path)) == sorted(s.bag for s in specs)

    rec = bags.read_bag(tmp_path / specs[0].bag)
    assert rec.tags["day"] == specs[0].day and rec.tags["trajectory"] == specs[0].trajectory
    assert rec.tags["controller"].startswith("jacobian_")
    assert len(rec.streams["motor_state"]) == specs[0].steps

    splits = dataset.load_splits(tmp_path, log=quiet)
    by_split = {name: {e.tags["bag"] for e in episodes} for name, episodes in splits.items()}
    assert by_split["traj"] == {s.bag for s in specs if s.family == "T"}
    assert by_split["date"] == {s.bag for s in specs if s.day == 1 and s.family != "T"}
    assert by_split["train"] | by_split["test"] == {s.bag for s in specs if s.split is None}
    assert by_split["train"] and by_split["test"]
    assert all(e.obs.shape[1] == 24 and np.all(np.isfinite(e.obs)) for e in splits["train"])

    again = campaign.run_campaign(tmp_path, TINY, seed=3, workers=2, progress=False)
    assert all(e["status"] == "ok (earlier run)" for e in again["episodes"])


def test_an_episode_the_operator_stops_keeps_its_ticks_up_to_the_stop(tmp_path, monkeypatch):
    spec = campaign.plan(TINY, seed=3)[0]
    monkeypatch.setattr(campaign, "STOP_ERROR", 1e-4)  # every tracking error is beyond it
    row = campaign.run_one(spec, tmp_path)
    assert row["status"] == "ok" and "mm from its target" in row["stopped"]
    assert 1 < row["steps"] < spec.steps
    rec = bags.read_bag(tmp_path / spec.bag)
    assert len(rec.streams["motor_state"]) == len(rec.streams["motor_command"]) == row["steps"]


def test_plan_is_reproducible_and_covers_the_paper_design():
    small = campaign.plan(campaign.SCALES["small"], seed=0)
    assert small == campaign.plan(campaign.SCALES["small"], seed=0)
    assert small != campaign.plan(campaign.SCALES["small"], seed=1)
    assert {s.trajectory for s in small} == set(campaign.TRAJECTORIES) and len(campaign.TRAJECTORIES) == 16
    assert {s.day for s in small} == set(range(6))
    assert all(s.split == "traj" for s in small if s.family == "T")
    assert all(s.split == "date" for s in small if s.day == 5)
    assert all(s.day < 5 for s in small if s.family == "T")
    # of the test shapes only the held-out "T" family is recorded, and only into D_traj
    for scale in ("small", "paper"):
        episodes = small if scale == "small" else campaign.plan(campaign.SCALES["paper"], seed=0)
        learnable = [s for s in episodes if s.split != "traj"]
        recorded = {s.family for s in learnable} | {s.trajectory for s in learnable}
        assert not recorded & set(TEST_SHAPES), recorded & set(TEST_SHAPES)
    # recording order: in turns over the days, so the first six episodes cover all six days
    paper = campaign.plan(campaign.SCALES["paper"], seed=0)
    assert {s.day for s in campaign._interleaved(paper)[:6]} == set(range(6))
    assert sorted(s.name for s in campaign._interleaved(paper)) == sorted(s.name for s in paper)
    kinds = {s.noise["kind"] for s in small}
    assert kinds == {"none", "control", "reference"}
    assert {s.noise.get("frequency") for s in small if s.noise["kind"] != "none"} == {"1Hz", "5Hz", "stochastic"}
    assert {s.controller["mode"] for s in small} == {"hybrid", "pd"}
    assert len({s.controller["k_p"] for s in small}) == len(small)
    steps = sum(s.steps for s in small)
    assert abs(steps - campaign.SCALES["small"].steps) < 0.1 * campaign.SCALES["small"].steps
    starts = [s.start_ns for s in small]
    assert len(set(starts)) == len(starts)


def test_payloads_change_only_the_payload_of_a_share_of_the_pool():
    plain = campaign.plan(campaign.SCALES["small"], seed=0)
    loaded = campaign.plan(replace(campaign.SCALES["small"], payload_fraction=0.5, max_payload=0.08), seed=0)
    assert [replace(s, payload=0.0) for s in loaded] == plain
    assert all(s.payload == 0.0 for s in loaded if s.split is not None)
    pool = [s for s in loaded if s.split is None]
    carrying = [s.payload for s in pool if s.payload > 0.0]
    assert 0.3 * len(pool) < len(carrying) < 0.7 * len(pool)
    assert max(carrying) <= 0.08 and len(set(carrying)) == len(carrying)


def test_an_episodes_payload_reaches_the_plant_and_its_tags(tmp_path):
    spec = replace(campaign.plan(TINY, seed=5)[0], duration=0.5, steps=26)
    tips = []
    for payload in (0.0, 0.1):
        campaign.run_one(replace(spec, payload=payload), tmp_path / str(payload))
        rec = bags.read_bag(tmp_path / str(payload) / spec.bag)
        assert rec.tags["payload"] == payload
        tips.append(rec.streams["tip_pose"].fields["position"])
    assert np.linalg.norm(tips[1] - tips[0], axis=1).mean() > 1e-3  # the 100 g payload sags the tip


def test_same_seed_records_the_same_bytes(tmp_path):
    spec = replace(campaign.plan(TINY, seed=5)[0], duration=0.5, steps=26)
    rows = [campaign.run_one(spec, tmp_path / name) for name in ("a", "b")]
    assert [r["status"] for r in rows] == ["ok", "ok"]
    files = [next((tmp_path / name / spec.bag).glob("*.mcap")).read_bytes() for name in ("a", "b")]
    assert files[0] == files[1]


@pytest.mark.slow
def test_the_plan_table_sums_each_scales_plan_and_is_written_between_its_markers(tmp_path, capsys):
    paper = campaign.plan(campaign.SCALES["paper"], seed=0)
    steps = sum(s.steps for s in paper)
    doc = tmp_path / "data.md"
    doc.write_text(f"# Data\n<!-- {campaign.PLAN_MARKERS}:begin -->\nold\n<!-- {campaign.PLAN_MARKERS}:end -->\nend\n")
    assert campaign.main(["--plan", "--doc", str(doc)]) == 0
    row = next(line for line in doc.read_text().splitlines() if line.startswith("| paper |"))
    assert row.startswith(f"| paper | {len(paper)} | {steps:,} | {steps * 0.02 / 3600:.2f} h |")
    assert "old" not in doc.read_text() and doc.read_text().endswith("end\n")
    assert f"--doc {doc}`" in doc.read_text() and "| paper |" in capsys.readouterr().out
    assert campaign.main(["--plan", "--doc", str(tmp_path / "none.md")]) == 1
    assert "none.md" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # a doc is only written from a plan, never beside a recording
        campaign.main(["--out", str(tmp_path / "out"), "--doc", str(doc)])
    assert "--doc goes with --plan" in capsys.readouterr().err and not (tmp_path / "out").exists()
