"""Bags -> dataset: alignment by stamp, counted gaps, splits by tags, the cache and its rebuilds."""

import numpy as np
import pytest

from tdcr_core import bags
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import LENGTHS, TIP_POSE, TIP_POSITION, TIP_ROTVEC, U_MAX, VELOCITIES
from tdcr_core.recorder import Recorder
from tdcr_training import dataset
from tdcr_training.episode import content_hash

START = 1_767_254_400_000_000_000


def tick_data(steps, seed):
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 0.01, (steps, 24))
    obs[:, 20] += 0.76
    obs[:, TIP_ROTVEC] = rng.normal(0.0, 0.2, (steps, 3))
    cmd = apply_constraint(rng.normal(0.0, 0.005, (steps, 9)))
    windows = obs[:, None, TIP_POSE] + rng.normal(0.0, 1e-3, (steps, 50, 6))
    return obs, cmd, windows


def write_episode(path, steps=60, seed=0, tags=None, drop=(), shuffle=False, extra=(), jitter=0, edit=None):
    """A bag of `steps` ticks; drop: (topic key, tick) pairs left out; extra: (topic key, stamp);
    jitter [ns]: uniform noise on the tick stamps, as a driver stamping with its clock has;
    edit(obs, cmd, stamps): changes the data in place before it is written."""
    obs, cmd, windows = tick_data(steps, seed)
    stamps = START + np.arange(steps) * bags.TICK_NS
    stamps += np.random.default_rng(seed).integers(-jitter, jitter + 1, steps)
    if edit:
        edit(obs, cmd, stamps)
    messages = []
    for t, stamp in enumerate(stamps.tolist()):
        parts = {"motor_state": lambda r, s, t=t: r.motor_state(s, obs[t, LENGTHS], obs[t, VELOCITIES]),
                 "tip_pose": lambda r, s, t=t: r.tip_pose(s, obs[t, TIP_POSITION],
                                                          bags.rotvec_to_quat(obs[t, TIP_ROTVEC])),
                 "reference": lambda r, s, t=t: r.reference(s, windows[t]),
                 "motor_command": lambda r, s, t=t: r.motor_command(s, cmd[t])}
        messages += [(key, stamp, write) for key, write in parts.items() if (key, t) not in drop]
    messages += [(key, stamp, lambda r, s, key=key: getattr(r, key)(s, *_filler(key))) for key, stamp in extra]
    if shuffle:  # arrival order across and within topics must not matter
        order = np.random.default_rng(seed + 1).permutation(len(messages))
        messages = [messages[i] for i in order]
    with Recorder(path, tags=tags or {}) as recorder:
        for _key, stamp, write in messages:
            write(recorder, stamp)
    return obs, cmd, windows


def _filler(key):
    return {"motor_state": (np.zeros(9), np.zeros(9)), "tip_pose": (np.zeros(3), [0.0, 0.0, 0.0, 1.0]),
            "reference": (np.zeros((50, 6)),), "motor_command": (np.zeros(9),)}[key]


def quiet(*_):
    pass


def test_rows_are_aligned_by_stamp_whatever_the_arrival_order(tmp_path):
    obs, cmd, windows = write_episode(tmp_path / "ep", steps=50, shuffle=True, jitter=4_000_000)
    episodes, report = dataset.align(bags.read_bag(tmp_path / "ep"))
    assert len(episodes) == 1 and report.rows == 50 and not report.problems()
    e = episodes[0]
    assert np.array_equal(e.obs[:, :18], obs[:, :18]) and np.array_equal(e.obs[:, TIP_POSITION], obs[:, TIP_POSITION])
    assert np.allclose(e.obs[:, 21:], obs[:, 21:], atol=1e-12)
    assert np.array_equal(e.cmd, cmd)
    assert np.array_equal(e.ref[:, :3], windows[:, 0, :3])  # r_t = window[0]: the target for o_{t+1}
    assert np.allclose(e.ref[:, 3:], windows[:, 0, 3:], atol=1e-12)


def test_missing_messages_cut_the_episode_and_are_counted(tmp_path):
    stray = START + 10 * bags.TICK_NS + bags.TICK_NS // 2  # between two ticks
    write_episode(tmp_path / "ep", steps=60,
                  drop=[("motor_command", 20), ("tip_pose", 40), ("reference", 41), ("motor_state", 55)],
                  extra=[("motor_command", stray), ("reference", START + 5 * bags.TICK_NS)])
    episodes, report = dataset.align(bags.read_bag(tmp_path / "ep"), dataset.AlignConfig(min_length=5, max_fill=0))
    assert report.ticks == 59
    assert report.missing == {"tip_pose": 1, "motor_command": 1, "reference": 1}
    assert report.unmatched == {"tip_pose": 1, "motor_command": 2, "reference": 1}  # tick 55 had no motor_state
    assert report.duplicates["reference"] == 1
    assert report.gaps == 1
    # pieces: 0-19, 21-39, 42-54, 56-59 (the last shorter than min_length)
    assert [len(e) for e in episodes] == [20, 19, 13]
    assert report.short_rows == 4 and report.rows == 52
    assert [e.tags["piece"] for e in episodes] == [0, 1, 2]
    assert episodes[1].tags["start_stamp_ns"] == START + 21 * bags.TICK_NS
    assert any("1 ticks without motor_command" in problem for problem in report.problems())


def test_short_mocap_gaps_are_bridged_and_counted(tmp_path):
    obs, _, _ = write_episode(tmp_path / "ep", steps=60, drop=[("tip_pose", t) for t in (10, 11, 12, *range(30, 42))])
    episodes, report = dataset.align(bags.read_bag(tmp_path / "ep"), dataset.AlignConfig(max_fill=10))
    assert report.missing["tip_pose"] == 15 and report.filled == 3
    assert [len(e) for e in episodes] == [30, 18]  # the 12-tick gap is too long: cut
    assert [e.tags["filled_tip_poses"] for e in episodes] == [3, 0]
    fraction = (np.arange(10, 13) - 9) / 4
    expected = obs[9, TIP_POSITION] + fraction[:, None] * (obs[13, TIP_POSITION] - obs[9, TIP_POSITION])
    assert np.allclose(episodes[0].obs[10:13, TIP_POSITION], expected)
    assert np.allclose(episodes[0].obs[:10, TIP_POSITION], obs[:10, TIP_POSITION])
    assert any("3 ticks without tip_pose bridged" in problem for problem in report.problems())


def test_tip_pose_in_another_frame_is_refused(tmp_path):
    with bags.BagWriter(tmp_path / "ep") as writer:
        for key in bags.REQUIRED_TOPICS:
            writer.add_topic(bags.topic_name(key), bags.TOPICS[key].msgtype)
        for t in range(3):
            stamp = START + t * bags.TICK_NS
            writer.write("/tdcr/motor_state", stamp, bags.motor_state_cdr(stamp, np.zeros(9), np.zeros(9)))
            writer.write("/tdcr/tip_pose", stamp, bags.tip_pose_cdr(stamp, np.zeros(3), [0, 0, 0, 1], "mocap_world"))
            writer.write("/tdcr/reference", stamp, bags.reference_cdr(stamp, np.zeros((50, 6))))
            writer.write("/tdcr/motor_command", stamp, bags.motor_command_cdr(stamp, np.zeros(9)))
    with pytest.raises(dataset.DatasetError, match="mocap_world"):
        dataset.align(bags.read_bag(tmp_path / "ep"))


CAMPAIGN = [  # (name, trajectory, day, noise kind, split hint)
    ("d0_circle", "circle", 0, "none", None), ("d0_random", "random", 0, "control", None),
    ("d1_star", "star", 1, "none", None), ("d1_wave", "wave", 1, "reference", None),
    ("d2_O", "O", 2, "none", None), ("d2_spiral", "spiral", 2, "control", None),
    ("d3_line", "line", 3, "control", None), ("d4_B", "B", 4, "none", None),
    ("d1_T", "T", 1, "control", None), ("d3_T", "T", 3, "none", None),
    ("d5_R", "R", 5, "none", None), ("d5_circle", "circle", 5, "control", None),
    ("d4_forced", "polygon", 4, "none", "test"),
]


@pytest.fixture
def campaign_dir(tmp_path):
    for k, (name, trajectory, day, noise, hint) in enumerate(CAMPAIGN):
        write_episode(tmp_path / "bags" / name, steps=30 + 5 * k, seed=k,
                      tags={"trajectory": trajectory, "day": day, "noise": {"kind": noise}, "split": hint})
    return tmp_path / "bags"


def names(episodes):
    return sorted({e.tags["bag"] for e in episodes})


def test_splits_follow_the_tags(campaign_dir):
    splits = dataset.load_splits(campaign_dir, log=quiet)
    assert set(splits) == set(dataset.SPLITS)
    assert names(splits["traj"]) == ["d1_T", "d3_T"]
    assert names(splits["date"]) == ["d5_R", "d5_circle"]
    pool = {n for n, _, day, _, hint in CAMPAIGN if hint is None and day != 5 and "_T" not in n}
    assert set(names(splits["train"])) | set(names(splits["test"])) == pool | {"d4_forced"}
    assert not set(names(splits["train"])) & set(names(splits["test"]))
    assert "d4_forced" in names(splits["test"])
    steps = {s: sum(len(e) for e in splits[s]) for s in splits}
    assert 0.1 < steps["test"] / (steps["train"] + steps["test"]) < 0.5
    assert set(names(splits["small"])) < set(names(splits["train"]))
    assert 0.4 <= steps["small"] / steps["train"] < 0.8
    train_days = sorted({e.tags["day"] for e in splits["train"]})
    assert {e.tags["day"] for e in splits["2days"]} == set(train_days[:2])
    assert names(splits["2days"]) == sorted(e.tags["bag"] for e in splits["train"] if e.tags["day"] in train_days[:2])
    assert splits["clean"] and all(e.tags["noise"]["kind"] == "none" for e in splits["clean"])
    assert names(splits["clean"]) == sorted(e.tags["bag"] for e in splits["train"] if e.tags["noise"]["kind"] == "none")
    again = dataset.split(dataset.load_dataset(campaign_dir, log=quiet).episodes)
    assert all(names(again[s]) == names(splits[s]) for s in splits)
    other = dataset.split(dataset.load_dataset(campaign_dir, log=quiet).episodes, dataset.SplitConfig(seed=7))
    assert set(names(other["train"])) | set(names(other["test"])) == pool | {"d4_forced"}


def test_the_test_split_holds_a_minimum_number_of_bags(campaign_dir):
    episodes = dataset.load_dataset(campaign_dir, log=quiet).episodes
    few = dataset.split(episodes, dataset.SplitConfig(test_fraction=0.01, min_test_bags=1))
    more = dataset.split(episodes, dataset.SplitConfig(test_fraction=0.01, min_test_bags=20))
    assert len(set(names(few["test"])) - {"d4_forced"}) == 1
    # eight pool bags: the minimum is capped at a quarter of them
    assert len(set(names(more["test"])) - {"d4_forced"}) == 2


def test_bad_split_hint_is_refused(campaign_dir):
    write_episode(campaign_dir / "odd", tags={"trajectory": "O", "day": 0, "split": "validation"})
    with pytest.raises(dataset.DatasetError, match="validation"):
        dataset.load_splits(campaign_dir, log=quiet)


def test_cache_is_reused_and_rebuilt_when_a_bag_changes(campaign_dir, tmp_path):
    first = dataset.build(campaign_dir, log=quiet)
    assert first.build["bags_read"] == len(CAMPAIGN)
    assert (campaign_dir / dataset.DEFAULT_CACHE / "episodes.npz").is_file()
    again = dataset.build(campaign_dir, log=quiet)
    assert again.build["bags_read"] == 0 and again.build["bags_from_cache"] == len(CAMPAIGN)
    assert content_hash(again.episodes) == content_hash(first.episodes)

    # re-record one bag with other content, retag another through its sidecar
    changed = campaign_dir / "d0_circle"
    for file in changed.iterdir():
        file.unlink()
    changed.rmdir()
    new_obs, _, _ = write_episode(changed, steps=44, seed=99, tags={"trajectory": "circle", "day": 0})
    (campaign_dir / "d1_star" / bags.TAGS_FILE).write_text("day: 2\n")
    lines = []
    rebuilt = dataset.build(campaign_dir, log=lines.append)
    assert rebuilt.build["bags_read"] == 2 and rebuilt.build["bags_from_cache"] == len(CAMPAIGN) - 2
    assert any("messages/s" in line for line in lines)
    by_bag = {e.tags["bag"]: e for e in rebuilt.episodes}
    assert len(by_bag["d0_circle"]) == 44 and np.array_equal(by_bag["d0_circle"].obs[:, LENGTHS], new_obs[:, LENGTHS])
    assert by_bag["d1_star"].tags["day"] == 2 and by_bag["d1_star"].tags["tags_source"].endswith(bags.TAGS_FILE)

    # a cache directory loads on its own, and still notices changed bags
    cache = campaign_dir / dataset.DEFAULT_CACHE
    from_cache = dataset.load_splits(cache, log=quiet)
    assert sum(len(v) for k, v in from_cache.items() if k in dataset.HINTS) == len(rebuilt.episodes)
    write_episode(campaign_dir / "late", tags={"trajectory": "wave", "day": 1})
    assert dataset.load_dataset(cache, log=quiet).build["bags_read"] == 1


def test_build_dataset_command_prints_rate_and_splits(campaign_dir, capsys):
    assert dataset.main([str(campaign_dir), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "messages/s" in out and "traj" in out and "2days" in out



IMPLAUSIBLE = {  # check -> edit making a bag fail it
    "u_max": lambda obs, cmd, stamps: cmd.__imul__(4 * U_MAX / np.abs(cmd).max()),
    "zero_sum": lambda obs, cmd, stamps: cmd.__setitem__((slice(10, 20), 0), cmd[10:20, 0] + 0.2 * U_MAX),
    "tip_units": lambda obs, cmd, stamps: obs.__setitem__((slice(None), TIP_POSITION), obs[:, TIP_POSITION] * 1e3),
    "stamps": lambda obs, cmd, stamps: stamps.__isub__(np.arange(len(stamps)) * bags.TICK_NS // 2),
    "finite": lambda obs, cmd, stamps: obs.__setitem__((slice(5, 36), 18), np.nan),
}


@pytest.mark.parametrize("check", sorted(IMPLAUSIBLE))
def test_an_implausible_bag_is_refused_naming_the_bag_and_the_check(tmp_path, check):
    write_episode(tmp_path / "bags" / "good", steps=60, seed=1)
    write_episode(tmp_path / "bags" / "bad", steps=60, seed=2, edit=IMPLAUSIBLE[check])
    with pytest.raises(dataset.DatasetError, match=f"bags/bad: implausible bag, check {check}: "):
        dataset.build(tmp_path / "bags", log=quiet)
    skipped = dataset.build(tmp_path / "bags", config=dataset.AlignConfig(on_bad_episode="skip"), log=quiet)
    assert {e.tags["bag"] for e in skipped.episodes} == {"good"}
    counts = skipped.build["bad_episodes"]
    assert counts["bags_skipped"] == 1 and counts["ticks_cut"] == 0 and counts["failing_ticks"][check] > 0


def test_nan_tip_poses_are_skipped_or_cut_and_counted(tmp_path, capsys):
    """One bag with 31 NaN tip poses among good ones: skip or cut, not abort everything."""
    root = tmp_path / "bags"
    for k in range(3):
        write_episode(root / f"good{k}", steps=60, seed=k)
    obs, _, _ = write_episode(root / "nan", steps=90, seed=7, edit=IMPLAUSIBLE["finite"])
    assert dataset.main([str(root)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "nan: implausible bag, check finite: 31 ticks" in err

    cut = dataset.build(root, config=dataset.AlignConfig(on_bad_episode="cut"), log=quiet)
    pieces = [e for e in cut.episodes if e.tags["bag"] == "nan"]
    assert [len(e) for e in pieces] == [5, 54]  # ticks 5-35 cut out
    assert all(np.isfinite(e.obs).all() for e in cut.episodes)
    assert np.array_equal(pieces[1].obs[:, TIP_POSITION], obs[36:, TIP_POSITION])
    report = next(r for r in cut.reports if r.bag == "nan")
    assert report.cut == 31 and report.implausible == {"finite": 31} and not report.skipped
    assert cut.build["bad_episodes"] == {"policy": "cut", "bags_skipped": 0, "bags_cut": 1, "ticks_cut": 31,
                                         "failing_ticks": {"finite": 31}}
    assert len([e for e in cut.episodes if e.tags["bag"] != "nan"]) == 3

    assert dataset.main([str(root), "--on-bad-episode", "skip"]) == 0
    assert "1 bag(s) skipped, 0 ticks cut from 0 bag(s); failing ticks per check: finite 31" in capsys.readouterr().out
