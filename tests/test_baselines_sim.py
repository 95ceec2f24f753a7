"""The hybrid Jacobian baseline on the simulated robot (in-process: plant, mocap, resampler)."""

import numpy as np

from tdcr_controller.jacobian import JacobianController
from tdcr_core.trajectories import make_trajectory
from tdcr_training.rollout import run_episode


def test_hybrid_tracks_a_small_circle_on_the_simulated_robot():
    # A small circle near the axis keeps the approach and the episode short (about 8 s simulated).
    trajectory = make_trajectory("O", size=0.04, center=(0.02, 0.0), height=0.765)
    result = run_episode(JacobianController("hybrid", k_p=4.0, rotation_weight=0.057), trajectory,
                         duration=trajectory.tracking_start + 3.0)
    _, e_p, e_r = result.tracking_errors()
    assert result.pose_valid.mean() > 0.9
    assert e_p.mean() < 4e-3 and e_p.max() < 10e-3
    assert np.degrees(e_r).mean() < 2.0
    # It really moved along the circle: about half way round in 3 s, ~40 mm from the start.
    start = result.true_pose[int(round(trajectory.tracking_start / 0.02)), :3]
    assert np.linalg.norm(result.true_pose[-1, :3] - start) > 0.02
