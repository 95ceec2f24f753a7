"""Bags -> dataset: aligned episodes, a content-hashed cache, and the paper's splits.

    splits = load_splits("datasets/sim")     # a bag directory (cache in <dir>/dataset_cache) or a cache
    splits["train"], splits["test"], splits["traj"], splits["date"]        # lists of Episode
    splits["small"], splits["2days"], splits["clean"]                      # subsets of train

Alignment (docs/architecture.md, "Tick and stamps"). A tick is a motor_state header stamp. Row t
holds o_t = (motor_state, tip_pose of tick t), u_t = the motor_command stamped with tick t and
r_t = window[0] of the reference stamped with tick t (the target for o_{t+1}). Messages are
matched by header stamp within `stamp_tolerance`, never by arrival order. A tick that lacks
any of the three is not a row; the episode is cut there, as it is where consecutive ticks are
more than 1.5 DT (or less than 0.5 DT) apart (a driver that missed ticks), and pieces shorter
than `min_length` rows are left out. Every such tick, every message that matches no tick and
every duplicate stamp is counted in the bag's AlignmentReport; build_dataset prints the counts.
Short runs of ticks without a tip pose (mocap gaps: the bridge publishes nothing for a stale
tick) are bridged instead of cut when every other message is there: up to `max_fill` ticks,
the tip pose is interpolated between the measured neighbours (linear position, slerp rotation);
the report counts them and each episode's tag `filled_tip_poses` says how many rows it has.

Cache: <cache>/episodes.npz (arrays) + <cache>/dataset.json (tags, reports, per-bag sha256 over
the bag's files). On load the hashes are recomputed; bags that changed, appeared or vanished are
re-read, the rest come from the cache.

Splits (paper, "Dataset"), decided from the tags:
- traj: every episode whose trajectory family is the held-out one ("T");
- date: every other episode of the held-out day (5);
- train / test: the rest (the first five days without "T"), split per bag (all pieces of one
  recording go to the same side) in a seeded order until `test_fraction` of the steps and at
  least `min_test_bags` bags (at most a quarter of them) are in test;
- a tag `split` (train, test, traj or date) overrides these rules for its bag;
- small: a seeded half of train (by steps); 2days: the train episodes of two days (default: the
  two earliest train days); clean: the train episodes recorded without noise.
"""

import argparse
import hashlib
import json
import multiprocessing
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from tdcr_core import bags, pcc
from tdcr_core.observation import BASE_FRAME, DT, SECTIONS, U_MAX, quat_to_rotvec
from tdcr_core.topics import NAMESPACE
from tdcr_training.episode import Episode

CACHE_FORMAT = 1
DEFAULT_CACHE = "dataset_cache"
SPLITS = ("train", "test", "traj", "date", "small", "2days", "clean")
HINTS = ("train", "test", "traj", "date")
BAD_EPISODE_POLICIES = ("fail", "skip", "cut")
# A tip farther from the base than the backbone is long is not in metres (mm: 1000x); the
# margin leaves room for the mocap calibration and noise.
REACH = 1.2 * pcc.nominal_geometry().total_length
U_MAX_TOLERANCE = 1e-6 * U_MAX  # [m/s] float rounding of a saturated command
ZERO_SUM_TOLERANCE = 1e-3 * U_MAX  # [m/s] largest section sum of a constrained command
PERIOD_TOLERANCE = 0.1  # the median tick period may differ from DT by this fraction
CHECKS = {  # plausibility check -> what a failing tick holds
    "finite": "NaN or infinite values (or a zero-norm tip quaternion)",
    "u_max": f"commands beyond u_max = {U_MAX * 1e3:.2f} mm/s",
    "zero_sum": "commands whose section sums are not zero (the constraint)",
    "tip_units": f"tip positions farther than {REACH:.2f} m from the base (not in metres?)",
    "stamps": "tick stamps that are unset or not DT apart",
}


@dataclass(frozen=True)
class AlignConfig:
    """How bag messages become rows: topic namespace, stamp matching, short pieces, tip-pose gaps, bad bags."""

    namespace: str = NAMESPACE
    stamp_tolerance: float = 1e-3  # [s] header stamps closer than this are the same tick
    min_length: int = 2  # [rows] shorter pieces are left out (and counted)
    max_fill: int = 10  # [ticks] longest run without a tip pose that is interpolated (0: none)
    on_bad_episode: str = "fail"  # an implausible bag: fail (refuse it), skip it, or cut its bad ticks out


@dataclass(frozen=True)
class SplitConfig:
    """How episodes are split (module docstring): held-out family and day, test share, subsets, seed."""

    held_out_family: str = "T"
    held_out_day: int = 5
    test_fraction: float = 0.2
    min_test_bags: int = 20  # test holds at least this many bags (at most a quarter of the pool)
    small_fraction: float = 0.5
    two_days: tuple = ()  # days of the 2days subset; empty: the two earliest train days
    seed: int = 0


@dataclass
class AlignmentReport:
    """What aligning one bag kept and left out, by cause."""

    bag: str
    tags_source: str
    ticks: int = 0  # motor_state messages with distinct stamps
    rows: int = 0  # rows that made it into episodes
    messages: int = 0  # messages read (all topics)
    missing: dict = field(default_factory=dict)  # topic -> ticks without a message
    unmatched: dict = field(default_factory=dict)  # topic -> messages whose stamp is no tick
    duplicates: dict = field(default_factory=dict)  # topic -> messages repeating a stamp
    gaps: int = 0  # places where consecutive ticks are not DT apart
    filled: int = 0  # ticks whose tip pose was interpolated (counted in missing too)
    pieces: int = 0  # episodes made from this bag
    short_rows: int = 0  # complete rows left out in pieces shorter than min_length
    implausible: dict = field(default_factory=dict)  # plausibility check -> ticks failing it
    skipped: bool = False  # the whole bag was left out (--on-bad-episode skip, or a bag-wide check)
    cut: int = 0  # ticks left out by --on-bad-episode cut

    def problems(self) -> list[str]:
        """Human-readable list of everything that did not become a row."""
        out = []
        for label, counts in (("ticks without", self.missing), ("unmatched", self.unmatched),
                              ("duplicate stamps on", self.duplicates)):
            out += [f"{n} {label} {topic}" for topic, n in counts.items() if n]
        if self.gaps:
            out.append(f"{self.gaps} gaps between ticks")
        if self.filled:
            out.append(f"{self.filled} ticks without tip_pose bridged by interpolation")
        if self.short_rows:
            out.append(f"{self.short_rows} rows in pieces shorter than the minimum length")
        out += [f"{n} ticks with {CHECKS[check]}" for check, n in self.implausible.items() if n]
        if self.skipped:
            out.append("bag skipped as implausible")
        elif self.cut:
            out.append(f"{self.cut} implausible ticks cut out")
        return out


class DatasetError(ValueError):
    """A bag whose content cannot form dataset rows (the message names the bag)."""


def align(recording: bags.Recording, config: AlignConfig = AlignConfig(),
          name: str | None = None) -> tuple[list[Episode], AlignmentReport]:
    """Episodes and AlignmentReport of one Recording (see module docstring); `name` (default: the
    bag directory's name) identifies the bag in the episodes' tags ("bag", "name")."""
    name = name or recording.path.name
    report = AlignmentReport(bag=name, tags_source=recording.tags_source)
    report.messages = sum(len(s) for s in recording.streams.values())
    tolerance = int(round(config.stamp_tolerance * 1e9))
    if not 0 <= tolerance < bags.TICK_NS // 2:
        raise ValueError(f"stamp_tolerance must be in [0, {DT / 2}) s, got {config.stamp_tolerance}")
    if config.on_bad_episode not in BAD_EPISODE_POLICIES:
        raise ValueError(f"on_bad_episode must be one of {BAD_EPISODE_POLICIES}, got {config.on_bad_episode!r}")
    _check_frames(recording)

    state = recording.streams["motor_state"]
    order = np.argsort(state.stamps, kind="stable")
    ticks, first = np.unique(state.stamps[order], return_index=True)
    keep = order[first]
    report.ticks = len(ticks)
    report.duplicates["motor_state"] = len(state) - len(ticks)

    matched, hits = {}, {}
    for key in ("tip_pose", "motor_command", "reference"):
        stream = recording.streams[key]
        index, hit, unmatched, duplicates = _match(ticks, stream.stamps, tolerance)
        matched[key], hits[key] = index, hit
        report.missing[key] = int((~hit).sum())
        report.unmatched[key] = unmatched
        report.duplicates[key] = duplicates

    # Graph stamps jitter around DT (the driver stamps each tick with its clock when it runs);
    # a tick is missing where consecutive stamps are more than 1.5 DT apart.
    step = np.diff(ticks)
    breaks = (step > 1.5 * bags.TICK_NS) | (step < 0.5 * bags.TICK_NS)
    report.gaps = int(breaks.sum())

    tip = recording.streams["tip_pose"].fields
    tip_p = np.zeros((len(ticks), 3))
    tip_q = np.tile([0.0, 0.0, 0.0, 1.0], (len(ticks), 1))
    tip_p[hits["tip_pose"]] = tip["position"][matched["tip_pose"][hits["tip_pose"]]]
    tip_q[hits["tip_pose"]] = tip["quaternion"][matched["tip_pose"][hits["tip_pose"]]]
    poses = recording.streams["reference"].fields["poses"]
    if poses.ndim != 3 or poses.shape[1] == 0:
        raise DatasetError(f"{recording.path}: reference windows are empty")

    failing, first = _plausibility(recording, ticks, keep, matched, hits, tip_p, tip_q, poses)
    report.implausible = {check: int(mask.sum()) for check, mask in failing.items() if mask.any()}
    bad = np.zeros(len(ticks), bool)
    for mask in failing.values():
        bad |= mask
    if bad.any():
        check = next(c for c in CHECKS if c in report.implausible)
        if config.on_bad_episode == "fail":
            raise DatasetError(
                f"{recording.path}: implausible bag, check {check}: {report.implausible[check]} ticks with "
                f"{CHECKS[check]} ({first[check]}); --on-bad-episode skip or cut goes on without them")
        if config.on_bad_episode == "skip" or failing["stamps"].all():
            report.skipped = True
            return [], report
        report.cut = int(bad.sum())
        hits = {**hits, "tip_pose": hits["tip_pose"] & ~bad, "motor_command": hits["motor_command"] & ~bad}
        tip_p[bad], tip_q[bad] = 0.0, [0.0, 0.0, 0.0, 1.0]
    filled = _bridge_tip_gaps(tip_p, tip_q, hits, breaks, config.max_fill)
    report.filled = int(filled.sum())
    complete = (hits["tip_pose"] | filled) & hits["motor_command"] & hits["reference"]
    dts = recording.streams["reference"].fields["dt"]
    if len(dts) and np.any(np.abs(dts - DT) > 1e-9):
        raise DatasetError(f"{recording.path}: reference dt {np.unique(dts)} differs from the control period {DT} s")

    episodes = []
    for start, stop in _runs(complete, breaks):
        if stop - start < config.min_length:
            report.short_rows += stop - start
            continue
        rows = slice(start, stop)
        s_idx = keep[rows]
        c_idx = matched["motor_command"][rows]
        r_idx = matched["reference"][rows]
        target = poses[r_idx, 0, :]
        obs = np.concatenate([
            state.fields["position"][s_idx], state.fields["velocity"][s_idx],
            tip_p[rows], quat_to_rotvec(tip_q[rows]).reshape(-1, 3)], axis=1)
        ref = np.concatenate([target[:, :3], quat_to_rotvec(target[:, 3:]).reshape(-1, 3)], axis=1)
        cmd = recording.streams["motor_command"].fields["velocity"][c_idx]
        piece = len(episodes)
        tags = {**_json_tags(recording.tags), "bag": name, "piece": piece, "tags_source": recording.tags_source,
                "start_stamp_ns": int(ticks[start]), "filled_tip_poses": int(filled[rows].sum())}
        tags["name"] = f"{name}#{piece}"
        episodes.append(Episode(obs=obs, cmd=cmd, ref=ref, tags=tags))
        report.rows += stop - start
    report.pieces = len(episodes)
    return episodes, report


def _plausibility(recording, ticks, keep, matched, hits, tip_p, tip_q, poses):
    """Per check of CHECKS, the mask of the ticks failing it, and a description of the first one.

    Only messages matched to a tick are judged. A bag whose stamps are unset or whose median
    tick period is not DT fails "stamps" as a whole (every tick).
    """
    state = recording.streams["motor_state"].fields
    command = np.zeros((len(ticks), 9))
    command[hits["motor_command"]] = recording.streams["motor_command"].fields["velocity"][
        matched["motor_command"][hits["motor_command"]]]
    target = np.zeros((len(ticks), poses.shape[2]))
    target[hits["reference"]] = poses[matched["reference"][hits["reference"]], 0]
    quat_norm = np.linalg.norm(tip_q, axis=1)
    with np.errstate(invalid="ignore"):
        finite = (np.isfinite(state["position"][keep]).all(1) & np.isfinite(state["velocity"][keep]).all(1)
                  & np.isfinite(tip_p).all(1) & np.isfinite(tip_q).all(1) & (quat_norm > 0.5)
                  & np.isfinite(command).all(1) & np.isfinite(target).all(1))
        peak = np.where(finite, np.abs(command).max(1), 0.0)
        sums = np.where(finite, np.abs(command[:, np.asarray(SECTIONS)].sum(-1)).max(1), 0.0)
        distance = np.where(finite, np.linalg.norm(tip_p, axis=1), 0.0)
    period = np.median(np.diff(ticks)) / 1e9 if len(ticks) > 1 else DT
    stamps_bad = bool(np.any(ticks <= 0)) or abs(period - DT) > PERIOD_TOLERANCE * DT
    failing = {"finite": ~finite, "u_max": peak > U_MAX + U_MAX_TOLERANCE, "zero_sum": sums > ZERO_SUM_TOLERANCE,
               "tip_units": distance > REACH, "stamps": np.full(len(ticks), stamps_bad)}
    detail = {"finite": lambda t: f"first at tick index {t}",
              "u_max": lambda t: f"first at tick index {t}: {peak[t] * 1e3:.2f} mm/s",
              "zero_sum": lambda t: f"first at tick index {t}: a section sums to {sums[t] * 1e3:.3f} mm/s",
              "tip_units": lambda t: f"first at tick index {t}: {distance[t]:.3g} from the base",
              "stamps": lambda t: f"first stamp {ticks[0]} ns, median period {period * 1e3:.2f} ms, "
                                  f"expected {DT * 1e3:.0f} ms"}
    first = {check: detail[check](int(np.argmax(mask))) for check, mask in failing.items() if mask.any()}
    return failing, first


def _bridge_tip_gaps(tip_p, tip_q, hits, breaks, max_fill):
    """Interpolate the tip pose over runs of at most `max_fill` ticks without one (in place).

    Only runs between two measured poses, with every other message present and no missed tick,
    are bridged: position linearly, rotation by slerp, both in the tick index. Returns the mask
    of the filled ticks.
    """
    filled = np.zeros(len(tip_p), bool)
    have, others = hits["tip_pose"], hits["motor_command"] & hits["reference"]
    t = 0
    while t < len(tip_p):
        if have[t]:
            t += 1
            continue
        end = t
        while end < len(tip_p) and not have[end]:
            end += 1
        before, after = t - 1, end  # the measured neighbours
        if (0 <= before and after < len(tip_p) and end - t <= max_fill and others[t:end].all()
                and not breaks[before:after].any()):
            fraction = (np.arange(t, end) - before) / (after - before)
            tip_p[t:end] = tip_p[before] + fraction[:, None] * (tip_p[after] - tip_p[before])
            slerp = Slerp([0.0, 1.0], Rotation.from_quat(tip_q[[before, after]]))
            tip_q[t:end] = slerp(fraction).as_quat()
            filled[t:end] = True
        t = end
    return filled


def _check_frames(recording):
    for key in ("tip_pose", "reference"):
        frames = set(recording.streams[key].frame_ids)
        if frames - {BASE_FRAME}:
            raise DatasetError(
                f"{recording.path}: {recording.streams[key].topic} is in frame(s) {sorted(frames)}, "
                f"expected {BASE_FRAME}")


def _match(ticks, stamps, tolerance):
    """For each tick, the index of the message stamped within tolerance (first of duplicates)."""
    order = np.argsort(stamps, kind="stable")
    unique, first = np.unique(stamps[order], return_index=True)
    duplicates = len(stamps) - len(unique)
    index = np.zeros(len(ticks), np.int64)
    hit = np.zeros(len(ticks), bool)
    if len(unique):
        pos = np.clip(np.searchsorted(unique, ticks), 1, len(unique)) - 1
        for candidate in (pos, np.minimum(pos + 1, len(unique) - 1)):
            close = np.abs(unique[candidate] - ticks) <= tolerance
            take = close & ~hit
            index[take] = order[first[candidate[take]]]
            hit |= take
    matched_messages = len(np.unique(index[hit]))
    return index, hit, len(unique) - matched_messages, duplicates


def _runs(complete, breaks):
    """(start, stop) of maximal runs of complete ticks not crossing a break."""
    cut = np.zeros(len(complete) + 1, bool)
    cut[1:-1] = breaks
    runs, start = [], None
    for t in range(len(complete)):
        if start is not None and (cut[t] or not complete[t]):
            runs.append((start, t))
            start = None
        if start is None and complete[t]:
            start = t
    if start is not None:
        runs.append((start, len(complete)))
    return runs


def _json_tags(tags):
    return json.loads(json.dumps(bags._plain(tags)))


def bag_hash(path: Path) -> str:
    """sha256 over the names and contents of a bag's files (metadata, storage, tags.yaml)."""
    digest = hashlib.sha256()
    for file in bags.bag_files(path):
        digest.update(file.name.encode() + b"\0")
        try:
            with open(file, "rb") as f:
                while chunk := f.read(1 << 20):
                    digest.update(chunk)
        except FileNotFoundError:
            raise bags.BagError(f"{file}: listed in {Path(path) / 'metadata.yaml'} but missing") from None
        digest.update(b"\0")
    return digest.hexdigest()


def _read_one(job):
    path, name, config = job
    recording = bags.read_bag(path, namespace=config.namespace)
    episodes, report = align(recording, config, name)
    return name, episodes, report


@dataclass
class Dataset:
    """Episodes of a bag directory with their per-bag reports; what the cache holds."""

    root: Path
    episodes: list
    reports: list
    hashes: dict  # bag name (relative to root) -> sha256
    build: dict  # what the last build did: bags read, messages, seconds, rate

    @property
    def messages(self) -> int:
        """Messages read from all bags."""
        return sum(r.messages for r in self.reports)


def build(root: str | Path, cache_dir: str | Path | None = None, config: AlignConfig = AlignConfig(), workers: int = 1,
          force: bool = False, log=print) -> Dataset:
    """Read (or update from the cache) every bag below `root`; writes and returns the Dataset.

    Bags whose content hash matches the cache come from it; others are read (in `workers`
    processes). `log` gets one line per bag with problems and a summary with the build rate.
    """
    root = Path(root)
    cache_dir = Path(cache_dir) if cache_dir else root / DEFAULT_CACHE
    paths = [path for path in bags.find_bags(root) if cache_dir not in path.parents]
    if not paths:
        raise FileNotFoundError(f"no rosbag2 directories (with metadata.yaml) found below {root}")
    names = [_bag_name(root, path) for path in paths]
    if len(set(names)) != len(names):
        raise DatasetError(f"bag names below {root} are not unique")
    hashes = {name: bag_hash(path) for name, path in zip(names, paths)}
    cached = None if force else _load_cache(cache_dir, config)
    reuse = {}
    if cached is not None:
        for name, digest in hashes.items():
            if cached.hashes.get(name) == digest:
                reuse[name] = ([e for e in cached.episodes if e.tags["bag"] == name],
                               next(r for r in cached.reports if r.bag == name))
    todo = [(path, name, config) for name, path in zip(names, paths) if name not in reuse]
    if cached is not None and not todo and set(cached.hashes) == set(hashes):
        log(f"all {len(names)} bag(s) unchanged: dataset loaded from {cache_dir}")
        cached.build = {"bags": len(names), "bags_read": 0, "bags_from_cache": len(names), "messages_read": 0,
                        "seconds": 0.0, "messages_per_second": None, "workers": workers,
                        "bad_episodes": bad_episode_counts(cached.reports, config.on_bad_episode)}
        return cached
    started = time.perf_counter()
    results = {}
    if todo:
        if workers > 1 and len(todo) > 1:
            with multiprocessing.get_context("spawn").Pool(min(workers, len(todo))) as pool:
                for name, episodes, report in pool.imap_unordered(_read_one, todo):
                    results[name] = (episodes, report)
        else:
            for job in todo:
                name, episodes, report = _read_one(job)
                results[name] = (episodes, report)
    seconds = time.perf_counter() - started
    episodes, reports = [], []
    for name in names:
        group, report = results.get(name) or reuse[name]
        episodes += group
        reports.append(report)
    read_messages = sum(results[n][1].messages for n in results)
    summary = {"bags": len(names), "bags_read": len(results), "bags_from_cache": len(reuse),
               "messages_read": read_messages, "seconds": round(seconds, 3),
               "messages_per_second": round(read_messages / seconds, 1) if seconds > 0 and read_messages else None,
               "workers": workers, "bad_episodes": bad_episode_counts(reports, config.on_bad_episode)}
    dataset = Dataset(root=root.resolve(), episodes=episodes, reports=reports, hashes=hashes, build=summary)
    _write_cache(cache_dir, dataset, config)
    for report in reports:
        if report.problems() and report.bag in results:
            log(f"{root / report.bag}: {'; '.join(report.problems())}")
    untagged = [r.bag for r in reports if r.tags_source == "defaults"]
    if untagged:
        log(f"{len(untagged)} bag(s) carry no tags and use the defaults (put a {bags.TAGS_FILE} in the bag "
            f"directory to set trajectory, day, noise, ...): {', '.join(untagged)}")
    if results:
        log(f"read {len(results)} bag(s), {read_messages} messages in {seconds:.2f} s: "
            f"{summary['messages_per_second']:.0f} messages/s ({workers} worker(s)); "
            f"{len(reuse)} bag(s) unchanged, from the cache")
    else:
        log(f"{len(hashes)} bag(s) unchanged, {len(cached.hashes) - len(reuse)} gone: cache {cache_dir} updated")
    return dataset


def bad_episode_counts(reports: list[AlignmentReport], policy: str) -> dict:
    """What --on-bad-episode did: bags skipped, bags cut and ticks cut out, ticks failing each check."""
    failing = {}
    for report in reports:
        for check, n in report.implausible.items():
            failing[check] = failing.get(check, 0) + n
    return {"policy": policy, "bags_skipped": sum(r.skipped for r in reports),
            "bags_cut": sum(bool(r.cut) and not r.skipped for r in reports),
            "ticks_cut": sum(r.cut for r in reports if not r.skipped), "failing_ticks": failing}


def _bag_name(root, path):
    return str(Path(path).relative_to(root)) if Path(path) != root else Path(path).name


def _write_cache(cache_dir, dataset, config):
    cache_dir.mkdir(parents=True, exist_ok=True)
    lengths = [len(e) for e in dataset.episodes]
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)

    def stack(attr, width):
        parts = [getattr(e, attr) for e in dataset.episodes]
        return np.concatenate(parts) if parts else np.zeros((0, width))

    arrays_path = cache_dir / "episodes.npz"
    tmp = cache_dir / "episodes.tmp.npz"
    np.savez(tmp, obs=stack("obs", 24), cmd=stack("cmd", 9), ref=stack("ref", 6), offsets=offsets)
    tmp.replace(arrays_path)
    doc = {
        "format": CACHE_FORMAT,
        "root": str(dataset.root),
        "align": asdict(config),
        "hashes": dataset.hashes,
        "arrays_sha256": _file_hash(arrays_path),
        "episodes": [e.tags for e in dataset.episodes],
        "reports": [asdict(r) for r in dataset.reports],
        "build": dataset.build,
    }
    tmp = cache_dir / "dataset.tmp.json"
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.replace(cache_dir / "dataset.json")


def _file_hash(path):
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def _load_cache(cache_dir, config=None):
    """The cached Dataset, or None when absent, of another format or built with another config."""
    meta_path = Path(cache_dir) / "dataset.json"
    arrays_path = Path(cache_dir) / "episodes.npz"
    if not meta_path.is_file() or not arrays_path.is_file():
        return None
    doc = json.loads(meta_path.read_text())
    if doc.get("format") != CACHE_FORMAT or (config is not None and doc.get("align") != asdict(config)):
        return None
    if doc.get("arrays_sha256") != _file_hash(arrays_path):
        return None
    with np.load(arrays_path) as arrays:
        obs, cmd, ref, offsets = (arrays[k] for k in ("obs", "cmd", "ref", "offsets"))
    episodes = [Episode(obs=obs[a:b], cmd=cmd[a:b], ref=ref[a:b], tags=tags)
                for a, b, tags in zip(offsets[:-1], offsets[1:], doc["episodes"])]
    reports = [AlignmentReport(**r) for r in doc["reports"]]
    return Dataset(root=Path(doc["root"]), episodes=episodes, reports=reports, hashes=doc["hashes"],
                   build=doc.get("build", {}))


def load_dataset(path: str | Path, cache_dir: str | Path | None = None, config: AlignConfig = AlignConfig(),
                 workers: int = 1, log=print) -> Dataset:
    """Dataset of a bag directory (updating its cache) or of a cache directory.

    A cache whose bag directory still exists is checked against it (and rebuilt where bags
    changed); a cache on its own (bags moved away) is used as it is.
    """
    path = Path(path)
    if (path / "dataset.json").is_file():
        doc = json.loads((path / "dataset.json").read_text())
        root = Path(doc.get("root", ""))
        if root.is_dir() and bags.find_bags(root):
            return build(root, cache_dir=path, config=AlignConfig(**doc["align"]), workers=workers, log=log)
        dataset = _load_cache(path)
        if dataset is None:
            raise DatasetError(f"{path}: dataset cache is unreadable or of another format; rebuild it from the bags")
        log(f"bag directory {root} not found: using the cache {path} as it is")
        return dataset
    return build(path, cache_dir=cache_dir, config=config, workers=workers, log=log)


def _family(tags):
    return str(tags.get("family") or tags.get("trajectory") or "unknown")


def _noise_kind(tags):
    noise = tags.get("noise")
    return noise.get("kind", "unknown") if isinstance(noise, dict) else str(noise or "unknown")


def _order(names, seed, salt):
    """Seeded order of bag names that does not change when other bags are added."""
    return sorted(names, key=lambda n: hashlib.sha256(f"{seed}/{salt}/{n}".encode()).hexdigest())


def _take(groups, names, fraction, at_least=1):
    """Names from the front of `names` until they hold `fraction` of the steps and number at least `at_least`."""
    total = sum(sum(len(e) for e in groups[n]) for n in names)
    taken, steps = [], 0
    for name in names:
        if len(taken) >= at_least and steps >= fraction * total:
            break
        taken.append(name)
        steps += sum(len(e) for e in groups[name])
    return taken


def split(episodes: list[Episode], config: SplitConfig = SplitConfig()) -> dict[str, list[Episode]]:
    """The seven splits (see module docstring) as name -> list of Episode."""
    for e in episodes:
        hint = e.tags.get("split")
        if hint is not None and hint not in HINTS:
            raise DatasetError(f"{e.tags.get('name')}: tag split={hint!r}; expected one of {HINTS} or none")
    groups = {}
    for e in episodes:
        groups.setdefault(e.tags["bag"], []).append(e)
    side = {}
    for name, group in groups.items():
        tags = group[0].tags
        if tags.get("split"):
            side[name] = tags["split"]
        elif _family(tags) == config.held_out_family:
            side[name] = "traj"
        elif tags.get("day") == config.held_out_day:
            side[name] = "date"
        else:
            side[name] = "pool"
    pool = _order([n for n, s in side.items() if s == "pool"], config.seed, "test")
    if len(pool) > 1 and config.test_fraction > 0:
        test = set(_take(groups, pool, config.test_fraction, max(1, min(config.min_test_bags, len(pool) // 4))))
        if len(test) == len(pool):
            test.discard(pool[-1])
    else:
        test = set()
    for name in pool:
        side[name] = "test" if name in test else "train"
    out = {s: [e for n in groups if side[n] == s for e in groups[n]] for s in HINTS}
    train_names = [n for n in groups if side[n] == "train"]
    small = set(_take(groups, _order(train_names, config.seed, "small"), config.small_fraction))
    out["small"] = [e for n in train_names if n in small for e in groups[n]]
    train_days = sorted({e.tags.get("day") for e in out["train"] if e.tags.get("day") is not None})
    days = set(config.two_days) if config.two_days else set(train_days[:2])
    out["2days"] = [e for e in out["train"] if e.tags.get("day") in days]
    out["clean"] = [e for e in out["train"] if _noise_kind(e.tags) == "none"]
    return out


def load_splits(cache_or_bag_dir: str | Path, split_config: SplitConfig = SplitConfig(), workers: int = 1,
                log=print) -> dict[str, list[Episode]]:
    """name -> list of Episode for train, test, traj, date, small, 2days, clean."""
    return split(load_dataset(cache_or_bag_dir, workers=workers, log=log).episodes, split_config)


def describe_splits(splits: dict[str, list[Episode]]) -> str:
    """One line per split: episodes, steps, hours."""
    lines = []
    for name in SPLITS:
        episodes = splits[name]
        steps = sum(len(e) for e in episodes)
        lines.append(f"  {name:>6}: {len(episodes):5d} episodes {steps:9d} steps {steps * DT / 3600:7.3f} h")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """The build_dataset command; returns the exit status."""
    parser = argparse.ArgumentParser(
        description="Build the dataset (aligned episodes, cached) from a directory of TDCR bags and print its splits.")
    parser.add_argument("bags", type=Path, help="directory with rosbag2 recordings (searched recursively)")
    parser.add_argument("--cache", type=Path, default=None, help=f"cache directory (default: BAGS/{DEFAULT_CACHE})")
    parser.add_argument("--force", action="store_true", help="re-read every bag even if unchanged")
    parser.add_argument("--workers", type=int, default=1, help="processes reading bags in parallel")
    parser.add_argument("--namespace", default=NAMESPACE)
    parser.add_argument("--stamp-tolerance", type=float, default=AlignConfig.stamp_tolerance, metavar="SECONDS")
    parser.add_argument("--min-length", type=int, default=AlignConfig.min_length, metavar="ROWS")
    parser.add_argument("--max-fill", type=int, default=AlignConfig.max_fill, metavar="TICKS",
                        help="interpolate the tip pose over runs of at most this many ticks without one (0: cut)")
    parser.add_argument("--on-bad-episode", choices=BAD_EPISODE_POLICIES, default=AlignConfig.on_bad_episode,
                        help="an implausible bag (NaN, commands beyond u_max or off the zero-sum rule, tip not in "
                             "metres, bad stamps): fail (default), skip the bag, or cut its implausible ticks out")
    parser.add_argument("--test-fraction", type=float, default=SplitConfig.test_fraction)
    parser.add_argument("--min-test-bags", type=int, default=SplitConfig.min_test_bags)
    parser.add_argument("--held-out-day", type=int, default=SplitConfig.held_out_day)
    parser.add_argument("--held-out-family", default=SplitConfig.held_out_family)
    parser.add_argument("--two-days", type=int, nargs=2, default=None, metavar="DAY")
    parser.add_argument("--seed", type=int, default=SplitConfig.seed)
    args = parser.parse_args(argv)
    align_config = AlignConfig(args.namespace, args.stamp_tolerance, args.min_length, args.max_fill,
                               args.on_bad_episode)
    split_config = SplitConfig(args.held_out_family, args.held_out_day, args.test_fraction, args.min_test_bags,
                               two_days=tuple(args.two_days or ()), seed=args.seed)
    try:
        dataset = build(args.bags, args.cache, align_config, workers=args.workers, force=args.force)
        splits = split(dataset.episodes, split_config)
    except (bags.BagError, DatasetError, FileNotFoundError, ValueError) as error:
        print(f"build_dataset: {error}", file=sys.stderr)
        return 1
    rows = sum(r.rows for r in dataset.reports)
    ticks = sum(r.ticks for r in dataset.reports)
    print(f"{len(dataset.episodes)} episodes, {rows} rows from {ticks} ticks in {len(dataset.reports)} bags "
          f"({rows * DT / 3600:.3f} h)")
    bad = dataset.build["bad_episodes"]
    if bad["failing_ticks"]:
        print(f"implausible data (--on-bad-episode {bad['policy']}): {bad['bags_skipped']} bag(s) skipped, "
              f"{bad['ticks_cut']} ticks cut from {bad['bags_cut']} bag(s); failing ticks per check: "
              + ", ".join(f"{check} {n}" for check, n in bad["failing_ticks"].items()))
    print(describe_splits(splits))
    return 0


if __name__ == "__main__":
    sys.exit(main())
