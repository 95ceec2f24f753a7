"""The shipped model (tdcr_bringup/models/cpu) on the simulated robot: it holds a target off the
axis within the mocap's noise, and it never learnt from the test shapes it is evaluated on."""

import numpy as np

from tdcr_core.artifacts import ModelMetadata
from tdcr_core.resources import shipped_model_dir
from tdcr_core.trajectories import TEST_SHAPES
from tdcr_training.held_target import POSITION_GOAL, ROTATION_GOAL, held_target, main, steady_state_error

SHIPPED = shipped_model_dir()


def test_the_shipped_policy_holds_an_off_axis_target():
    _, target = held_target()
    assert np.linalg.norm(target[:2]) > 0.03  # off the axis
    e_p, e_r = steady_state_error(SHIPPED, seed=1)
    assert e_p <= POSITION_GOAL, f"steady-state position error {1e3 * e_p:.2f} mm"
    assert e_r <= ROTATION_GOAL, f"steady-state rotation error {np.degrees(e_r):.2f} deg"


def test_held_target_refuses_a_directory_without_a_model_naming_it(tmp_path, capsys):
    assert main(["--model", str(tmp_path)]) == 1
    assert str(tmp_path) in capsys.readouterr().err


def test_the_shipped_model_never_learnt_from_the_test_shapes():
    metadata = ModelMetadata.read(SHIPPED)
    for part in ("dynamics", "policy"):
        tags = getattr(metadata, part).training_data["tags"]
        seen = set(tags["trajectory"]) | set(tags["family"])
        assert seen and not seen & set(TEST_SHAPES), f"{part} was trained on {sorted(seen & set(TEST_SHAPES))}"
