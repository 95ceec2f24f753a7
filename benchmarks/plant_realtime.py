"""Real-time factor of the simulated TDCR: one plant in-process, and a parallel batch.

    python benchmarks/plant_realtime.py [--seconds 20] [--workers N]

Real-time factor = simulated seconds / wall-clock seconds. The batch figure is the total
simulated time of all workers over the batch's wall time (workers are spawned processes that
build their own plant, as parallel data collection does). Commands are smooth random motor
velocities, like a data-collection run.
"""

import argparse
import multiprocessing
import os
import time

import numpy as np


def episode(seed, seconds):
    """Build a plant, run `seconds` of smooth random commands; return (sim seconds, wall seconds)."""
    from tdcr_controller.constraint import apply_constraint
    from tdcr_controller.observation import DT, U_MAX
    from tdcr_driver.plant import TDCRPlant

    start = time.perf_counter()
    plant = TDCRPlant(seed=seed)
    o = plant.reset()
    rng = np.random.default_rng(seed)
    command = np.zeros(9)
    for _ in range(int(round(seconds / DT))):
        command = 0.97 * command + 0.03 * rng.normal(0, U_MAX, 9)
        o = plant.step(apply_constraint(command - 2.0 * o[:9]))
    return plant.time, time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per plant")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="processes in the batch")
    args = parser.parse_args()

    simulated, wall = episode(0, args.seconds)
    print(f"one plant, in-process: {simulated:.1f} s simulated in {wall:.2f} s wall "
          f"(plant construction and session start included): real-time factor {simulated / wall:.1f}x")

    context = multiprocessing.get_context("spawn")
    start = time.perf_counter()
    with context.Pool(args.workers) as pool:
        results = pool.starmap(episode, [(seed, args.seconds) for seed in range(1, args.workers + 1)])
    batch_wall = time.perf_counter() - start
    total = sum(s for s, _ in results)
    per_worker = [s / w for s, w in results]
    print(f"batch of {args.workers} spawned workers: {total:.1f} s simulated in {batch_wall:.2f} s wall "
          f"(process start-up included): aggregate real-time factor {total / batch_wall:.1f}x, "
          f"per worker {min(per_worker):.1f}x to {max(per_worker):.1f}x")


if __name__ == "__main__":
    main()
