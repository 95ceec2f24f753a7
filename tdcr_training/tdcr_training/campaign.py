"""The data campaign (paper, "Dataset") on the simulated robot, in one command.

    campaign --out datasets/sim                    # small default: minutes on a laptop
    campaign --out datasets/paper --scale paper    # the paper's size (about 5 h of robot time)
    campaign --plan [--doc docs/data.md]           # what each scale's plan records, nothing run
    build_dataset datasets/sim                     # then: bags -> episodes and splits

A Jacobian baseline (hybrid, or its PD form) with randomized gains tracks 16 distinct
trajectories: two "T" shapes (held out), nine paths of the six structured families and five
random paths (each a fixed path; episodes vary speed 1.0x / 1.7x / 2.5x, gains and excitation).
The other test shapes (R, O, B, line) are never recorded: the tracking evaluation runs on
shapes no model learnt from. Episodes carry control noise or reference noise switching at 1 Hz,
at 5 Hz or at random times, or none (about half of the data, as the paper's D_clean). Six
simulated days (the plant's `day`: parameters drifted, motor lengths re-zeroed at every
session) split the recording time: the last day is short and held out (D_date), the "T"
episodes are held out (D_traj), the rest is the five-day pool the dataset splits into train and
test.

Each episode runs in-process (tdcr_training.rollout: the plant, the simulated mocap, the
bridge's resampler, the controller and the reference of the graph, faster than real time)
and is written by the recorder core to one bag <out>/day<d>/<name>, exactly as the recorder
node writes the graph's topics, with its tags. <out>/manifest.json lists the plan and what
ran. The plan is a pure function of the scale and the seed; a rerun skips the episodes whose
bag is complete, so an interrupted campaign continues where it stopped.
"""

import argparse
import json
import multiprocessing
import os
import queue
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from tqdm import tqdm

from tdcr_core import bags
from tdcr_core.doc_markers import write_marked
from tdcr_core.observation import DT, U_MAX
from tdcr_core.trajectories import TEST_SHAPES, Trajectory

# The 16 trajectories: id -> (family, make_trajectory arguments). A fixed seed per path keeps
# each one the same path in every episode; the family "T" is the held-out one (D_traj). The
# other test shapes (R, O, B, line) are never recorded, so the tracking evaluation on them is
# held out from every episode a model learns from; structured and random paths take their place.
TRAJECTORIES = {
    "T": ("T", {"name": "T"}),
    "T-small": ("T", {"name": "T", "size": 0.06, "center": (0.0, 0.05)}),
    "circle-2": ("circle", {"name": "circle", "seed": 107}),
    "lissajous-2": ("lissajous", {"name": "lissajous", "seed": 108}),
    "star-2": ("star", {"name": "star", "seed": 109}),
    "random-5": ("random", {"name": "random", "seed": 205}),
    "circle": ("circle", {"name": "circle", "seed": 101}),
    "lissajous": ("lissajous", {"name": "lissajous", "seed": 102}),
    "spiral": ("spiral", {"name": "spiral", "seed": 103}),
    "star": ("star", {"name": "star", "seed": 104}),
    "wave": ("wave", {"name": "wave", "seed": 105}),
    "polygon": ("polygon", {"name": "polygon", "seed": 106}),
    "random-1": ("random", {"name": "random", "seed": 201}),
    "random-2": ("random", {"name": "random", "seed": 202}),
    "random-3": ("random", {"name": "random", "seed": 203}),
    "random-4": ("random", {"name": "random", "seed": 204}),
}
HELD_OUT_FAMILY = "T"
SPEEDS = (1.0, 1.7, 2.5)
NOISE_KINDS = ("none", "control", "reference")
NOISE_FREQUENCIES = ("1Hz", "5Hz", "stochastic")
FIRST_SESSION = datetime(2026, 3, 2, 9, 0, tzinfo=UTC)  # epoch of day 0's stamps
PAUSE = 30.0  # [s] between episodes of a session (stamps only)
HOLD = 1.0  # [s] recorded after the trajectory ends
PARTIAL_DIR = ".partial"  # bags being written
PLAN_MARKERS = "campaign_plan"  # where `campaign --plan --doc FILE` writes the plans
# [m] The operator's stop: an episode ends when the measured tip is this far from its target.
# Randomised gains, mostly at 2.5x or with control noise, at times lose the robot, which then
# swings far off its path; the episodes that keep it stay within this. (Fast tip motion alone
# is no reason: control noise near the straight pose, where the levers are longest, moves the
# tip faster than any test shape runs.)
STOP_ERROR = 0.10


@dataclass(frozen=True)
class Scale:
    """The size and make-up of a campaign: steps, path durations, days and the shares of the held-out parts."""

    steps: int  # target number of recorded ticks
    path_duration: tuple  # [s] range of the structured and random paths' duration
    days: int = 6
    date_fraction: float = 0.03  # share of the steps on the held-out (last) day; paper 27,975 / 923,059
    traj_fraction: float = 0.032  # share of the "T" episodes; paper 29,532 / 923,059
    clean_fraction: float = 0.47  # share of episodes without noise; paper D_clean 333,031 / 707,732
    # Share of the pool's episodes (not D_date, not D_traj) that carry a tip payload, drawn uniformly
    # in [0, max_payload]; drawn from a generator of its own, so every other choice of the plan stays
    # the same as with no payloads.
    payload_fraction: float = 0.0
    max_payload: float = 0.1  # [kg]
    max_duration: float = float("inf")  # [s] cap per episode (tests)


SCALES = {
    "small": Scale(steps=30_000, path_duration=(20.0, 40.0)),
    "paper": Scale(steps=923_059, path_duration=(60.0, 300.0)),
}


@dataclass(frozen=True)
class EpisodeSpec:
    """One planned episode: trajectory, speed, controller, excitation noise, payload, seed, day and stamps."""

    index: int
    name: str
    day: int
    trajectory: str
    family: str
    speed: float
    path_duration: float | None  # [s] requested for structured / random paths (None: a test shape)
    duration: float  # [s] recorded
    controller: dict  # JacobianController arguments
    noise: dict
    payload: float
    seed: int
    split: str | None
    start_ns: int
    steps: int = field(default=0)

    @property
    def bag(self) -> str:
        """The bag's path below the campaign directory."""
        return f"day{self.day}/{self.name}"

    def tags(self) -> dict:
        """The tags recorded with the bag (tdcr_core.bags): where the episode came from."""
        gains = {k: v for k, v in self.controller.items() if k != "mode"}
        return {"trajectory": self.trajectory, "family": self.family, "speed": self.speed,
                "controller": f"jacobian_{self.controller['mode']}", "gains": gains, "noise": self.noise,
                "payload": self.payload, "day": self.day, "seed": self.seed, "split": self.split,
                "episode": self.index, "source": "campaign (in-process, simulated robot)"}


def make_trajectory(trajectory_id: str, speed: float = 1.0, path_duration: float = 30.0) -> Trajectory:
    """The reference of one of the 16 trajectories (path_duration: structured and random paths only)."""
    from tdcr_core.trajectories import make_trajectory as build

    _, arguments = TRAJECTORIES[trajectory_id]
    arguments = dict(arguments)
    if arguments["name"] not in TEST_SHAPES:
        arguments["duration"] = path_duration
    return build(speed=speed, **arguments)


def _controller(rng):
    mode = "hybrid" if rng.random() < 0.6 else "pd"
    gains = {"mode": mode, "k_p": round(float(rng.uniform(0.5, 3.5)), 3),
             "k_ff": round(float(rng.uniform(0.7, 1.2)), 3),
             "rotation_weight": round(float(rng.uniform(0.0, 0.04)), 4),
             "damping": round(float(rng.uniform(1.5, 3.0)), 3)}
    if mode == "pd":
        gains["k_d"] = round(float(rng.uniform(0.0, 0.15)), 3)
    return gains


def _noise(rng, clean):
    if clean:
        return {"kind": "none"}
    kind = NOISE_KINDS[1 + int(rng.integers(2))]
    noise = {"kind": kind, "frequency": NOISE_FREQUENCIES[int(rng.integers(3))]}
    if kind == "control":
        noise["amplitude"] = round(float(rng.uniform(0.1, 0.5)) * U_MAX, 6)  # [m/s] std of the raw-command offset
    else:
        noise["position_amplitude"] = round(float(rng.uniform(0.002, 0.010)), 5)  # [m]
        noise["rotation_amplitude"] = round(float(rng.uniform(0.01, 0.05)), 4)  # [rad]
    if noise["frequency"] == "stochastic":
        noise["mean_hold"] = round(float(rng.uniform(0.05, 1.0)), 3)  # [s] mean of the exponential hold times
    return noise


def plan(scale: Scale, seed: int = 0) -> list[EpisodeSpec]:
    """The campaign's episodes (deterministic in scale and seed), in recording order."""
    rng = np.random.default_rng(seed)
    held_out_day = scale.days - 1
    other = [t for t, (family, _) in TRAJECTORIES.items() if family != HELD_OUT_FAMILY]
    held = [t for t, (family, _) in TRAJECTORIES.items() if family == HELD_OUT_FAMILY]
    budgets = {"traj": scale.traj_fraction * scale.steps, "date": scale.date_fraction * scale.steps}
    pool_days = list(range(held_out_day)) or [0]
    for day in pool_days:
        budgets[day] = (scale.steps - budgets["traj"] - budgets["date"]) / len(pool_days)
    cycles = {"T": [], "other": []}  # trajectories in shuffled orders, repeated: all of them appear
    episodes = []
    # Clean or noisy by a golden-ratio sequence: close to clean_fraction even for a few episodes.
    phase = float(rng.random())
    for category, budget in budgets.items():
        used = 0
        while True:
            kind = "T" if category == "traj" else "other"
            if not cycles[kind]:
                cycles[kind] += [str(t) for t in rng.permutation(held if kind == "T" else other)]
            trajectory = cycles[kind][0]
            day = int(rng.choice(pool_days)) if category == "traj" else (
                held_out_day if category == "date" else category)
            speed = float(rng.choice(SPEEDS))
            shape = TRAJECTORIES[trajectory][1]["name"] in TEST_SHAPES
            path_duration = None if shape else round(float(rng.uniform(*scale.path_duration)), 1)
            duration = min(make_trajectory(trajectory, speed, path_duration).duration + HOLD, scale.max_duration)
            steps = int(round(duration / DT)) + 1
            duration = round((steps - 1) * DT, 2)  # a whole number of ticks: run_episode records `steps`
            # Stop before an episode that would overshoot the budget by more than half of itself.
            if used and used + steps / 2 > budget:
                break
            cycles[kind].pop(0)
            clean = (phase + 0.6180339887 * len(episodes)) % 1.0 < scale.clean_fraction
            episodes.append(dict(
                day=day, trajectory=trajectory, family=TRAJECTORIES[trajectory][0], speed=speed,
                path_duration=path_duration, duration=duration, controller=_controller(rng),
                noise=_noise(rng, clean), payload=0.0, seed=int(rng.integers(2**31)),
                split="traj" if category == "traj" else ("date" if category == "date" else None), steps=steps))
            used += steps
    payload_rng = np.random.default_rng([seed, 1])
    for e in episodes:
        if e["split"] is None and payload_rng.random() < scale.payload_fraction:
            e["payload"] = round(float(payload_rng.uniform(0.0, scale.max_payload)), 4)
    # Sessions: each day's episodes back to back from 09:00 of that day.
    episodes.sort(key=lambda e: (e["day"], e["seed"]))
    specs, clock = [], {}
    for index, e in enumerate(episodes):
        start = clock.get(e["day"], FIRST_SESSION.timestamp() + 86400.0 * e["day"])
        clock[e["day"]] = start + e["duration"] + PAUSE
        name = f"e{index:04d}_{e['trajectory']}_{e['speed']:.1f}x_{_noise_label(e['noise'])}"
        specs.append(EpisodeSpec(index=index, name=name, start_ns=int(round(start * 1e9)), **e))
    return specs


def plan_table(seed: int, doc: str | Path) -> str:
    """Markdown for `doc`: what the plan of each scale (with `seed`) records, before the operator's
    stop ends any episode early, and the command that wrote it."""
    lines = ["| scale | episodes | planned steps | robot time | steps per day 0-5 [%] (the last held out) | "
             "held out \"T\" [% of steps] | without noise [% of steps] | episodes at "
             + " / ".join(f"{v}x" for v in SPEEDS)
             + " | episodes " + " / ".join("without noise" if kind == "none" else f"with {kind} noise"
                                            for kind in NOISE_KINDS) + " |", "|---" * 9 + "|"]
    for name, scale in SCALES.items():
        specs = plan(scale, seed)
        steps = sum(spec.steps for spec in specs)

        def share(chosen, steps=steps):
            return 100.0 * sum(spec.steps for spec in chosen) / steps

        per_day = " / ".join(f"{share(s for s in specs if s.day == day):.1f}" for day in range(scale.days))
        held = f"{share(s for s in specs if s.family == HELD_OUT_FAMILY):.1f}"
        speeds = " / ".join(str(sum(s.speed == v for s in specs)) for v in SPEEDS)
        noises = " / ".join(str(sum(s.noise["kind"] == kind for s in specs)) for kind in NOISE_KINDS)
        lines.append(f"| {name} | {len(specs)} | {steps:,} | {steps * DT / 3600:.2f} h | {per_day} | {held} | "
                     f"{share(s for s in specs if s.noise['kind'] == 'none'):.1f} | {speeds} | {noises} |")
    lines += ["", f"`campaign --plan --seed {seed} --doc {doc}`: the plans, nothing recorded."]
    return "\n".join(lines)


def _noise_label(noise):
    return "clean" if noise["kind"] == "none" else f"{noise['kind']}-{noise['frequency']}"


# -- running one episode (in a worker process) -------------------------------------------------

_progress = None


def _init_worker(progress):
    global _progress
    _progress = progress


def simulate(spec: EpisodeSpec, sink=None, noise_free: bool = False):
    """Run one planned episode in process (its baseline and gains, excitation, day, seed and the
    operator's stop) and return its tdcr_training.rollout.RolloutResult; `sink` gets its TickRecords,
    `noise_free` as run_episode's. The same spec gives the same episode: what a bag of it recorded,
    tick for tick."""
    from tdcr_controller.excitation import from_tags
    from tdcr_controller.jacobian import JacobianController
    from tdcr_training.rollout import run_episode

    return run_episode(JacobianController(**spec.controller),
                       make_trajectory(spec.trajectory, spec.speed, spec.path_duration),
                       duration=spec.duration, payload=spec.payload, day=spec.day, seed=spec.seed, sink=sink,
                       excitation=from_tags(spec.noise, seed=spec.seed), stop_error=STOP_ERROR,
                       noise_free=noise_free)


def planned_specs(out_dir: str | Path) -> dict[str, EpisodeSpec]:
    """bag name -> EpisodeSpec of the episodes a campaign's manifest.json planned (FileNotFoundError
    without one: the bags were not recorded by this command)."""
    manifest = Path(out_dir) / "manifest.json"
    if not manifest.is_file():
        raise FileNotFoundError(f"{manifest}: no campaign manifest (bags recorded by tdcr_training.campaign have one)")
    names = [f.name for f in fields(EpisodeSpec)]
    specs = [EpisodeSpec(**{name: row[name] for name in names}) for row in json.loads(manifest.read_text())["episodes"]]
    return {spec.bag: spec for spec in specs}


def run_one(spec: EpisodeSpec, out_dir: Path, storage: str = "mcap") -> dict:
    """Record one episode into out_dir/<spec.bag>; returns a manifest row."""
    from tdcr_core.recorder import Recorder, TickSink
    from tdcr_sim.plant import PlantDivergedError

    final = Path(out_dir) / spec.bag
    # Written under a hidden directory (which find_bags skips) and moved into place when complete.
    partial = Path(out_dir) / PARTIAL_DIR / spec.name
    shutil.rmtree(partial, ignore_errors=True)
    partial.parent.mkdir(parents=True, exist_ok=True)
    final.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    row = {"name": spec.name, "bag": spec.bag, "planned_steps": spec.steps}
    sink = None
    try:
        with Recorder(partial, storage=storage, tags=spec.tags()) as recorder:
            sink = _ProgressSink(TickSink(recorder, spec.start_ns))
            result = simulate(spec, sink)
            sink.flush()
            counts = recorder.counts
        partial.rename(final)
        row.update(status="ok", steps=len(result), messages=counts,
                   stale_ticks=int((~result.pose_valid).sum()))
        if result.info["stopped"]:
            row["stopped"] = result.info["stopped"]
    except PlantDivergedError as error:
        shutil.rmtree(partial, ignore_errors=True)
        row.update(status="diverged", error=str(error), steps=0)
    finally:
        if sink is not None:
            sink.flush()
    row["wall_s"] = round(time.perf_counter() - started, 2)
    return row


class _ProgressSink:
    """Passes ticks on and reports their count to the main process every few hundred."""

    EVERY = 250

    def __init__(self, sink):
        self.sink = sink
        self.pending = 0

    def __call__(self, record):
        self.sink(record)
        self.pending += 1
        if self.pending >= self.EVERY:
            self.flush()

    def flush(self):
        """Report the ticks counted since the last report to the main process."""
        if self.pending and _progress is not None:
            _progress.put(self.pending)
        self.pending = 0


def _run_job(job):
    spec, out_dir, storage = job
    try:
        return run_one(spec, out_dir, storage)
    except Exception as error:  # keep the campaign going; the manifest says what failed
        return {"name": spec.name, "bag": spec.bag, "planned_steps": spec.steps, "status": "failed",
                "error": f"{type(error).__name__}: {error}", "steps": 0}


# -- the campaign -------------------------------------------------------------------------------

def _complete(out_dir, spec):
    """A bag from an earlier run that finished this very episode."""
    path = Path(out_dir) / spec.bag
    if not bags.is_bag(path):
        return False
    try:
        tags, _ = bags.read_tags(path)
    except bags.BagError:
        return False
    return json.loads(json.dumps(bags._plain(spec.tags()))) == {k: tags.get(k) for k in spec.tags()}


def _interleaved(specs):
    """Episodes in turns over the days (each day's first, then each day's second, ...), so a
    campaign stopped early still holds every day, the held-out one included."""
    rank, seen = {}, {}
    for spec in specs:
        rank[spec.name] = seen.get(spec.day, 0)
        seen[spec.day] = rank[spec.name] + 1
    return sorted(specs, key=lambda spec: (rank[spec.name], spec.day))


def run_campaign(out_dir: str | Path, scale: str | Scale = "small", seed: int = 0, workers: int = 1,
                 storage: str = "mcap", progress: bool = True, overrides: dict | None = None,
                 max_episodes: int | None = None) -> dict:
    """Plan and record the campaign into out_dir; returns the manifest (also out_dir/manifest.json).

    max_episodes: record only the first that many episodes of the plan in recording order (turns
    over the days), e.g. part of the paper-scale plan on a machine that cannot record all of it."""
    out_dir = Path(out_dir)
    chosen = replace(SCALES[scale], **(overrides or {})) if isinstance(scale, str) else scale
    specs = plan(chosen, seed)
    if max_episodes is not None:
        kept = {s.name for s in _interleaved(specs)[:max_episodes]}
        specs = [s for s in specs if s.name in kept]
    todo = _interleaved([s for s in specs if not _complete(out_dir, s)])
    out_dir.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    started = time.perf_counter()
    rows = {s.name: {"name": s.name, "bag": s.bag, "planned_steps": s.steps, "status": "ok (earlier run)",
                     "steps": s.steps} for s in specs if s not in todo}
    context = multiprocessing.get_context("spawn")
    ticks = context.Queue()
    bar_episodes = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="episodes", unit="ep",
                        disable=not progress, position=0)
    bar_steps = tqdm(total=sum(s.steps for s in todo), desc="steps", unit="step", unit_scale=True,
                     disable=not progress, position=1)
    try:
        with context.Pool(max(1, min(workers, len(todo) or 1)), initializer=_init_worker, initargs=(ticks,)) as pool:
            results = pool.imap_unordered(_run_job, [(s, out_dir, storage) for s in todo])
            remaining = len(todo)
            while remaining:
                try:
                    row = results.next(timeout=0.2)
                except multiprocessing.TimeoutError:
                    row = None
                _drain(ticks, bar_steps)
                if row is not None:
                    rows[row["name"]] = row
                    remaining -= 1
                    bar_episodes.update(1)
            _drain(ticks, bar_steps)
    finally:
        bar_steps.close()
        bar_episodes.close()
    wall = time.perf_counter() - started
    ordered = [rows[s.name] for s in specs]
    recorded = sum(r.get("steps", 0) for r in ordered if r["status"].startswith("ok"))
    manifest = {
        "campaign": {"scale": scale if isinstance(scale, str) else "custom", **asdict(chosen), "seed": seed,
                     "max_episodes": max_episodes,
                     "storage": storage, "trajectories": {k: v[0] for k, v in TRAJECTORIES.items()}},
        "episodes": [{**asdict(s), "tags": s.tags(), **rows[s.name]} for s in specs],
        "totals": {"episodes": len(specs), "ok": sum(r["status"].startswith("ok") for r in ordered),
                   "diverged": [r["name"] for r in ordered if r["status"] == "diverged"],
                   "failed": [r["name"] for r in ordered if r["status"] == "failed"],
                   "stopped": [r["name"] for r in ordered if r.get("stopped")],
                   "steps": recorded, "robot_time_h": round(recorded * DT / 3600, 3),
                   "wall_s": round(wall, 1), "workers": workers},
    }
    (out_dir / "manifest.json").write_text(json.dumps(bags._plain(manifest), indent=1))
    return manifest


def _drain(ticks, bar):
    while True:
        try:
            bar.update(ticks.get_nowait())
        except queue.Empty:
            return


def _print_plan(seed, doc):
    text = plan_table(seed, doc or "FILE")
    if doc is not None:
        try:
            write_marked(doc, PLAN_MARKERS, text)
        except (ValueError, OSError) as error:
            print(f"campaign: {error}", file=sys.stderr)
            return 1
    print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """The campaign command; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     epilog="Then: build_dataset OUT (bags -> episodes and the paper's splits).")
    parser.add_argument("--out", type=Path, help="output directory (bags and manifest.json)")
    parser.add_argument("--scale", choices=sorted(SCALES), default="small",
                        help="small (default, about 10 min of robot time) or paper (about 5 h); --plan shows both")
    parser.add_argument("--plan", action="store_true", help="print what each scale's plan records and stop")
    parser.add_argument("--doc", type=Path, help="with --plan: also write it between the file's campaign_plan markers")
    parser.add_argument("--steps", type=int, default=None, help="override the scale's target number of steps")
    parser.add_argument("--days", type=int, default=None, help="override the number of days (the last is held out)")
    parser.add_argument("--max-duration", type=float, default=None, help="cap each episode [s]")
    parser.add_argument("--payload-fraction", type=float, default=None,
                        help="share of the pool's episodes with a tip payload (default 0)")
    parser.add_argument("--max-payload", type=float, default=None,
                        help="[kg] their payloads are drawn uniformly up to this (default 0.1)")
    parser.add_argument("--max-episodes", type=int, default=None,
                        help="record only the first N episodes of the plan (in turns over the days)")
    # One episode per core: the workers record their own bags, the main process only counts progress.
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel processes (one per core)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", choices=sorted(bags.STORAGES), default="mcap")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.plan:
        return _print_plan(args.seed, args.doc)
    if args.doc is not None:
        parser.error("--doc goes with --plan")
    if args.out is None:
        parser.error("--out is required (or --plan)")
    overrides = {k: v for k, v in (("steps", args.steps), ("days", args.days), ("max_duration", args.max_duration),
                                   ("payload_fraction", args.payload_fraction), ("max_payload", args.max_payload))
                 if v is not None}
    if args.payload_fraction is not None and not 0.0 <= args.payload_fraction <= 1.0:
        parser.error("--payload-fraction must be in [0, 1]")
    if args.max_payload is not None and not 0.0 <= args.max_payload <= 1.0:
        parser.error("--max-payload must be in [0, 1] kg")
    if args.days is not None and args.days < 2:
        parser.error("--days must be at least 2 (the last day is held out)")
    if args.max_episodes is not None and args.max_episodes < 1:
        parser.error("--max-episodes must be at least 1")
    manifest = run_campaign(args.out, args.scale, args.seed, args.workers, args.storage,
                            progress=not args.no_progress, overrides=overrides, max_episodes=args.max_episodes)
    totals = manifest["totals"]
    print(f"{totals['ok']}/{totals['episodes']} episodes, {totals['steps']} steps "
          f"({totals['robot_time_h']:.3f} h of robot time) in {totals['wall_s']:.0f} s with {totals['workers']} "
          f"worker(s) -> {args.out}")
    if totals["stopped"]:
        print(f"{len(totals['stopped'])} episode(s) ended early by the operator's stop (tip more than "
              f"{STOP_ERROR * 1e3:.0f} mm from its target; see {args.out / 'manifest.json'})")
    if totals["diverged"]:
        # A runaway baseline is an outcome of random gains, not an error; its bag is left out.
        print(f"diverged (physics failed, no bag): {', '.join(totals['diverged'])}", file=sys.stderr)
    if totals["failed"]:
        print(f"failed: {', '.join(totals['failed'])} (see {args.out / 'manifest.json'})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
