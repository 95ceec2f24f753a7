"""Real-time factor of the simulated TDCR, side by side with a reference variant, and of a batch.

    python -m benchmarks.plant_realtime [--seconds 20] [--reference OVERRIDES.yaml] [--workers N]
    python -m benchmarks.plant_realtime --doc tdcr_sim/doc/simulated_robot.md   # also write the figures there

Real-time factor = simulated seconds / wall-clock seconds. Both plants (the default and the
default with the overrides of --reference, by default tdcr_sim/config/plant_spatial_2ms.yaml,
the slower exact-chord plant) run in this one process, alternating every simulated second, so
that both see the same load and their ratio means something on a busy machine. Figures: per
control step once built, and including construction and the session start (settling), as an
episode pays them. The batch figure is the total simulated time of N spawned workers (default
plant) over the batch's wall time, as parallel data collection runs. Commands are smooth random
motor velocities, like a data-collection run. --doc writes the printed figures between the
file's <!-- plant_realtime:begin --> and <!-- plant_realtime:end --> markers.
"""

import argparse
import multiprocessing
import os
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.machine import command_line, describe
from tdcr_core.doc_markers import check_marked, write_marked

CHUNK = 50  # control steps (1 s) per turn of each plant
SPATIAL_2MS = "tdcr_sim/config/plant_spatial_2ms.yaml"  # the default reference, as the output names it


class Episode:
    """One plant under smooth random commands, with its wall time split into build and steps."""

    def __init__(self, config, seed):
        from tdcr_sim.plant import TDCRPlant

        start = time.perf_counter()
        self.plant = TDCRPlant(config, seed=seed)
        self.o = self.plant.reset()
        self.build_wall = time.perf_counter() - start
        self.step_wall = 0.0
        self.rng = np.random.default_rng(seed)
        self.command = np.zeros(9)

    def run(self, steps):
        from tdcr_core.constraint import apply_constraint
        from tdcr_core.observation import LENGTHS, U_MAX

        start = time.perf_counter()
        for _ in range(steps):
            self.command = 0.97 * self.command + 0.03 * self.rng.normal(0, U_MAX, 9)
            self.o = self.plant.step(apply_constraint(self.command - 2.0 * self.o[LENGTHS]))
        self.step_wall += time.perf_counter() - start

    def physics(self):
        """Mean wall time [us] of one mj_step and of its tendon-including kinematics stage, from MuJoCo's timers."""
        import mujoco

        timer = self.plant.data.timer
        mean = [timer[int(t)].duration / max(1, timer[int(t)].number) * 1e6
                for t in (mujoco.mjtTimer.mjTIMER_STEP, mujoco.mjtTimer.mjTIMER_POS_KINEMATICS)]
        return mean[0], mean[1], self.plant.config.substeps

    def factors(self):
        """(real-time factor per step once built, real-time factor with construction and settling)."""
        simulated = self.plant.time
        return simulated / self.step_wall, simulated / (self.step_wall + self.build_wall)


def worker(seed, seconds):
    """A spawned worker: build the default plant, run `seconds`; return (sim seconds, wall seconds)."""
    from tdcr_core.observation import DT
    from tdcr_sim.plant import PlantConfig

    start = time.perf_counter()
    episode = Episode(PlantConfig.load(), seed)
    episode.run(int(round(seconds / DT)))
    return episode.plant.time, time.perf_counter() - start


def main():
    from tdcr_core.observation import DT
    from tdcr_core.resources import config_path
    from tdcr_sim.plant import PlantConfig, read_overrides

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per plant")
    parser.add_argument("--reference", default=None, metavar="OVERRIDES",
                        help="plant overrides of the reference (default: the package's config/plant_spatial_2ms.yaml)")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="processes in the batch (0: no batch)")
    parser.add_argument("--doc", type=Path, default=None, help="also write the figures between the file's markers")
    args = parser.parse_args()
    if not args.seconds > 0:
        parser.error("--seconds must be positive")

    try:
        reference_path = args.reference or config_path("tdcr_sim", "plant_spatial_2ms.yaml")
        config = PlantConfig.load()
        reference_config = config.replace(read_overrides(reference_path))
        if args.doc:
            check_marked(args.doc, ["plant_realtime"])
    except (OSError, ValueError) as error:
        sys.exit(f"plant_realtime: {error}")
    lines = [f"{describe()} before the run"]  # how far these figures are from an idle machine's

    def show(line):
        print(line, flush=True)
        lines.append(line)

    print(lines[0])

    plants = {"default": Episode(config, 0), "reference": Episode(reference_config, 0)}
    total = int(round(args.seconds / DT))
    for done in range(0, total, CHUNK):
        for episode in plants.values():
            episode.run(min(CHUNK, total - done))
    factors = {name: episode.factors() for name, episode in plants.items()}
    show(f"one plant in-process, {args.seconds:.0f} s simulated each, the two alternating every {CHUNK * DT:.0f} s:")
    for name, (per_step, with_build) in factors.items():
        label = "default" if name == "default" else f"reference ({args.reference or SPATIAL_2MS})"
        step, kinematics, substeps = plants[name].physics()
        show(f"  {label}: real-time factor {per_step:.1f}x per step once built, "
              f"{with_build:.1f}x with construction and session start; mj_step {step:.0f} us "
              f"(kinematics and tendons {kinematics:.0f} us), {substeps} per control step")
    ratio = [factors["default"][k] / factors["reference"][k] for k in range(2)]
    show(f"  default / reference: {ratio[0]:.2f}x per step, {ratio[1]:.2f}x with construction")

    if args.workers > 0:
        context = multiprocessing.get_context("spawn")
        start = time.perf_counter()
        with context.Pool(args.workers) as pool:
            results = pool.starmap(worker, [(seed, args.seconds) for seed in range(1, args.workers + 1)])
        batch_wall = time.perf_counter() - start
        simulated = sum(s for s, _ in results)
        per_worker = [s / w for s, w in results]
        show(f"batch of {args.workers} spawned workers (default plant): {simulated:.1f} s simulated in "
              f"{batch_wall:.2f} s wall (process start-up included): aggregate real-time factor "
              f"{simulated / batch_wall:.1f}x, per worker {min(per_worker):.1f}x to {max(per_worker):.1f}x")
    if args.doc:
        write_marked(args.doc, "plant_realtime",
                     "```\n" + "\n".join(lines) + f"\n```\n\n`{command_line('benchmarks.plant_realtime')}`")


if __name__ == "__main__":
    main()
