"""The shipped model (tdcr_bringup/models/cpu) on the simulated robot: it holds a target off the
axis within the mocap's noise, and it never learnt from the test shapes it is evaluated on."""

import numpy as np

from tdcr_controller.neural import NeuralController
from tdcr_core.artifacts import ModelMetadata
from tdcr_core.resources import shipped_model_dir
from tdcr_core.trajectories import SETTLE_TIME, TEST_SHAPES, Trajectory, make_trajectory
from tdcr_training.rollout import run_episode

SHIPPED = shipped_model_dir()

HOLD_SETTLE = 2.0  # [s] after the target is reached by the reference
HOLD_MEASURED = 1.0  # [s] of steady state measured after that


def held_target():
    """The approach of "O" to its first pose (off the axis), then that pose held."""
    shape = make_trajectory("O")
    hold_start = shape.tracking_start - SETTLE_TIME
    keep = shape.times <= hold_start
    times = np.append(shape.times[keep], hold_start + HOLD_SETTLE + HOLD_MEASURED)
    poses = np.vstack([shape.poses[keep], shape.sample(np.array([hold_start]))])
    return Trajectory(times, poses, name="held", tracking_start=hold_start + HOLD_SETTLE), poses[-1]


def test_the_shipped_policy_holds_an_off_axis_target():
    trajectory, target = held_target()
    assert np.linalg.norm(target[:2]) > 0.03  # off the axis
    result = run_episode(NeuralController(SHIPPED), trajectory, duration=trajectory.duration, seed=1)
    _, e_p, e_r = result.tracking_errors()  # the true tip over the last HOLD_MEASURED seconds
    assert 1e3 * e_p.mean() <= 0.5, f"steady-state position error {1e3 * e_p.mean():.2f} mm"
    assert np.degrees(e_r.mean()) <= 0.2, f"steady-state rotation error {np.degrees(e_r.mean()):.2f} deg"


def test_the_shipped_model_never_learnt_from_the_test_shapes():
    metadata = ModelMetadata.read(SHIPPED)
    for part in ("dynamics", "policy"):
        tags = getattr(metadata, part).training_data["tags"]
        seen = set(tags["trajectory"]) | set(tags["family"])
        assert seen and not seen & set(TEST_SHAPES), f"{part} was trained on {sorted(seen & set(TEST_SHAPES))}"
