"""The held-target check of a neural controller: does it settle on a set point off the axis?

    python -m tdcr_training.held_target [--model DIR] [--seed N]

The episode: the approach of "O" to its first pose (90 mm off the axis), then that pose
held. Measured: the mean error of the true tip over the last HOLD_MEASURED seconds, HOLD_SETTLE
seconds after the reference has reached the target. The goal (docs/neural_policy.md): at most
POSITION_GOAL and ROTATION_GOAL; the shipped model's test asserts it.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from tdcr_core.resources import shipped_model_dir
from tdcr_core.trajectories import SETTLE_TIME, Trajectory, make_trajectory

HOLD_SETTLE = 2.0  # [s] after the target is reached by the reference
HOLD_MEASURED = 1.0  # [s] of steady state measured after that
POSITION_GOAL = 0.5e-3  # [m]
ROTATION_GOAL = np.radians(0.2)  # [rad]


def held_target() -> tuple[Trajectory, np.ndarray]:
    """The approach of "O" to its first pose (off the axis), then that pose held; and the pose (6,)."""
    shape = make_trajectory("O")
    hold_start = shape.tracking_start - SETTLE_TIME
    keep = shape.times <= hold_start
    times = np.append(shape.times[keep], hold_start + HOLD_SETTLE + HOLD_MEASURED)
    poses = np.vstack([shape.poses[keep], shape.sample(np.array([hold_start]))])
    return Trajectory(times, poses, name="held", tracking_start=hold_start + HOLD_SETTLE), poses[-1]


def steady_state_error(model_dir, seed: int = 1) -> tuple[float, float]:
    """Mean position [m] and rotation [rad] error of the true tip over the held target's last
    HOLD_MEASURED seconds, for the neural controller of model_dir on the nominal simulated robot."""
    from tdcr_controller.neural import NeuralController
    from tdcr_training.rollout import run_episode

    trajectory, _ = held_target()
    result = run_episode(NeuralController(model_dir), trajectory, duration=trajectory.duration, seed=seed)
    _, e_p, e_r = result.tracking_errors()
    return float(e_p.mean()), float(e_r.mean())


def main(argv: list[str] | None = None) -> int:
    """Print the steady-state error on the held target and whether it meets the goal (exit 0 either way)."""
    default = shipped_model_dir()
    parser = argparse.ArgumentParser(description="Steady-state error of a neural controller on a held target off "
                                                 "the axis (simulated robot).")
    parser.add_argument("--model", type=Path, default=default, help=f"exported model directory (default {default})")
    parser.add_argument("--seed", type=int, default=1, help="plant and mocap noise seed (the test's: 1)")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    try:
        e_p, e_r = steady_state_error(args.model, args.seed)
    except (ValueError, FileNotFoundError) as error:
        print(f"held_target: {error}", file=sys.stderr)
        return 1
    met = e_p <= POSITION_GOAL and e_r <= ROTATION_GOAL
    print(f"{args.model}: held target off the axis, {HOLD_SETTLE:g} s after reaching it: {1e3 * e_p:.2f} mm / "
          f"{np.degrees(e_r):.3f} deg (goal <= {1e3 * POSITION_GOAL:g} mm / {np.degrees(ROTATION_GOAL):g} deg: "
          f"{'met' if met else 'missed'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
