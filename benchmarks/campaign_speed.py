"""Cost of the data campaign per recorded step, and what it projects for the paper-scale campaign.

Records the first N episodes of the paper plan (tdcr_training.campaign, in recording order) in
this process (one worker), each shortened to --duration seconds, into a temporary directory,
exactly as a campaign worker does (campaign.run_one). Prints ms of wall and of process CPU per
recorded step, the projected wall time of the full paper campaign at 1 and 2 workers (its
planned steps times the wall per step, divided by the workers: each worker has its own core),
the load average, and a breakdown per part timed with perf_counter around each call:

    controller   JacobianController.step (its pose error, Jacobian, inverse and constraint)
    plant        TDCRPlant.step (MuJoCo) and tip_samples
    mocap        SimulatedMocap.update and the bridge's Resampler (add_sample, add_tick, resolve)
    recorder     the sink: CDR encoding and the bag writer
    trajectory   Trajectory.window (the reference of each tick)
    excitation   reference and command noise
    rest         the episode loop itself, plant set-up, bag open and close

    python -m benchmarks.campaign_speed --episodes 2 --duration 20    (from the repository root)
"""

import argparse
import os
import tempfile
import time
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

from tdcr_core.observation import DT

PARTS = ("controller", "plant", "mocap", "recorder", "trajectory", "excitation")
_spent = defaultdict(float)


def _timed(part, function):
    def call(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            _spent[part] += time.perf_counter() - start
    return call


class _Timed:
    """A proxy that times the named methods of the object it wraps under `part`."""

    def __init__(self, target, part, methods):
        self._target = target
        for name in methods:
            setattr(self, name, _timed(part, getattr(target, name)))

    def __getattr__(self, name):
        return getattr(self._target, name)


def _instrument():
    """Wrap the parts that campaign.run_one and rollout.run_episode build, at their lookup sites."""
    import tdcr_controller.excitation as excitation
    import tdcr_controller.jacobian as jacobian
    import tdcr_core.recorder as recorder
    import tdcr_training.campaign as campaign
    import tdcr_training.rollout as rollout

    controller_class, tick_sink = jacobian.JacobianController, recorder.TickSink
    from_tags, make_trajectory = excitation.from_tags, campaign.make_trajectory
    make_plant, mocap_class, resampler_class = rollout.make_plant, rollout.SimulatedMocap, rollout.Resampler
    jacobian.JacobianController = lambda **kw: _Timed(controller_class(**kw), "controller", ("step",))
    recorder.TickSink = lambda *a: _timed("recorder", tick_sink(*a))
    excitation.from_tags = lambda *a, **kw: (lambda e: e and _Timed(e, "excitation", ("reference", "command")))(
        from_tags(*a, **kw))
    campaign.make_trajectory = lambda *a: _Timed(make_trajectory(*a), "trajectory", ("window",))
    rollout.make_plant = lambda *a: _Timed(make_plant(*a), "plant", ("step", "tip_samples"))
    rollout.SimulatedMocap = lambda *a, **kw: _Timed(mocap_class(*a, **kw), "mocap", ("update",))
    rollout.Resampler = lambda *a: _Timed(resampler_class(*a), "mocap", ("add_sample", "add_tick", "resolve"))


def main(argv=None):
    """Run the episodes and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=2, help="episodes of the paper plan (recording order)")
    parser.add_argument("--duration", type=float, default=20.0, help="[s] recorded per episode")
    parser.add_argument("--first", type=int, default=0, help="skip this many episodes of the plan first")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from tdcr_training import campaign

    plan = campaign.plan(campaign.SCALES["paper"])
    paper_steps = sum(spec.steps for spec in plan)
    steps = int(round(args.duration / DT)) + 1
    chosen = [replace(spec, duration=round((steps - 1) * DT, 2), steps=steps)
              for spec in campaign._interleaved(plan)[args.first:args.first + args.episodes]]
    _instrument()
    recorded = 0
    with tempfile.TemporaryDirectory(prefix="campaign_speed_") as out:
        wall, cpu = time.perf_counter(), time.process_time()
        for spec in chosen:
            row = campaign.run_one(spec, Path(out))
            recorded += row["steps"]
            print(f"{spec.name}: {row['status']}, {row['steps']} steps, {row['wall_s']:.2f} s "
                  f"({spec.controller['mode']}, noise {spec.noise['kind']})")
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if not recorded:
        raise SystemExit("campaign_speed: no episode recorded a step")
    per_step = wall / recorded
    print(f"\n{recorded} steps in {wall:.2f} s wall, {cpu:.2f} s CPU; load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())} on {os.cpu_count()} cores")
    print(f"per recorded step: {1e3 * per_step:.3f} ms wall, {1e3 * cpu / recorded:.3f} ms CPU")
    print(f"paper campaign ({paper_steps} steps): {paper_steps * per_step / 60:.1f} min wall at 1 worker, "
          f"{paper_steps * per_step / 120:.1f} min at 2 workers")
    print("\npart          ms/step   share")
    for part in (*PARTS, "rest"):
        seconds = _spent[part] if part != "rest" else wall - sum(_spent.values())
        print(f"{part:12s} {1e3 * seconds / recorded:8.3f} {100 * seconds / wall:6.1f} %")


if __name__ == "__main__":
    main()
