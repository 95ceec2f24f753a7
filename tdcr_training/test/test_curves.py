"""TensorBoard curves: every number of an epoch record becomes a scalar readable by TensorBoard."""

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from tdcr_training.curves import TrainingCurves, scalar_name


def test_epoch_records_become_tagged_scalars(tmp_path):
    curves = TrainingCurves(tmp_path)
    for epoch in (1, 2):
        curves.epoch({"epoch": epoch, "train_loss": 1.0 / epoch, "val_loss": 2.0 / epoch, "first_step_mm": 0.5,
                      "val_pos_mm": float("nan"), "seconds": 3.0}, epoch, lr=1e-3, windows_per_second=100.0)
    curves.close()
    events = EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"loss/train", "loss/val", "val/first_step_mm", "train/lr", "train/windows_per_second"} <= tags
    assert "val/val_pos_mm" not in tags, "a NaN is left out instead of breaking the plot"
    assert [(e.step, round(e.value, 6)) for e in events.Scalars("loss/val")] == [(1, 2.0), (2, 1.0)]
    assert scalar_name("val_rot_deg") == "val/val_rot_deg"
