"""Training curves for TensorBoard, beside the text lines: `tensorboard --logdir <out>/tensorboard`.

    curves = TrainingCurves(out_dir)
    curves.epoch(record, epoch, lr=optimizer.param_groups[0]["lr"], windows_per_second=n / seconds)
    curves.close()

Every number of an epoch's record goes out as a scalar: losses under loss/, validation errors
(per observation group: position mm, rotation deg, ...) under val/, the rest under train/.
"""

import math
import os
import threading
from pathlib import Path


def scalar_name(key: str) -> str:
    """TensorBoard tag of a record key."""
    if key.endswith("_loss"):
        return f"loss/{key[:-len('_loss')]}"
    if key.startswith(("val", "first", "last")):
        return f"val/{key}"
    return f"train/{key}"


class TrainingCurves:
    """A SummaryWriter in <out_dir>/tensorboard; resuming a run appends to the same directory.

    The curves are a side channel: when they cannot be written (a full disk), one line says so and
    they stop, so the error that matters (the checkpoint's, which keeps the earlier epochs) is the
    one the run reports, not masked by a failing flush on the way out."""

    def __init__(self, out_dir: str | os.PathLike):
        from torch.utils.tensorboard import SummaryWriter

        _quiet_writer_thread()
        self.log_dir = Path(out_dir) / "tensorboard"
        try:
            self._writer = SummaryWriter(log_dir=str(self.log_dir))
        except OSError as error:
            self._stop(error)

    def epoch(self, record: dict, epoch: int, lr: float, windows_per_second: float) -> None:
        """Write the numbers of one epoch's record plus the learning rate and throughput."""
        if self._writer is None:
            return
        values = {**record, "lr": lr, "windows_per_second": windows_per_second}
        try:
            for key, value in values.items():
                if key != "epoch" and isinstance(value, (int, float)) and math.isfinite(value):
                    self._writer.add_scalar(scalar_name(key), float(value), epoch)
            self._writer.flush()
        except OSError as error:
            self._stop(error)

    def close(self) -> None:
        """Flush and close the writer."""
        if self._writer is None:
            return
        try:
            self._writer.close()
        except OSError as error:
            self._stop(error)

    def _stop(self, error):
        # Beside the training's progress lines: stderr is kept for the one line of a failing run.
        print(f"warning: TensorBoard curves in {self.log_dir} stopped: {error}", flush=True)
        self._writer = None


def _quiet_writer_thread():
    """TensorBoard's writer thread hands a failed write to the flush waiting for it (epoch()
    flushes every epoch and turns the error into its one line) and then re-raises it, which would
    also print the thread's traceback."""
    previous = threading.excepthook
    if getattr(previous, "quiet_writer_thread", False):
        return

    def hook(args):
        if not (issubclass(args.exc_type, OSError) and type(args.thread).__name__ == "_AsyncWriterThread"):
            previous(args)

    hook.quiet_writer_thread = True
    threading.excepthook = hook
