"""When a command takes effect: the one-tick rule every loop follows (graph and in-process).

Tick k is the motor_state stamped t_k; it describes the robot at t_k. The command answering
tick k (motor_command stamped t_k) is applied from tick k + COMMAND_DELAY_TICKS on, so the motors
run it over [t_{k+1}, t_{k+2}] and o_{k+2} is the first observation it moves. It has to reach the
driver before tick k + 1 runs; one that comes later is a deadline miss: the driver keeps the
command it had (or zero) for that tick. `tdcr_training.rollout` applies the same rule, with the
time a tick's pose was decided standing in for the command's arrival.

No ROS here: the driver node feeds `DeadlineMonitor`, the rollout calls `applied_from`.
"""

import math
from collections import deque

COMMAND_DELAY_TICKS = 1  # the answer to tick k is applied from tick k + 1 on
RECENT_TICKS = 8  # ticks remembered to tell a late command for a tick of this run from a stray one


def applied_from(tick: int) -> int:
    """Index of the first tick at which the command answering `tick` is applied."""
    return tick + COMMAND_DELAY_TICKS


class DeadlineMonitor:
    """Counts deadline misses at the driver and how late commands come after their tick.

    `command(stamp_ns, received_ns)` for every accepted command (stamp: the tick it answers);
    `tick(stamp_ns, expecting)` at every tick, before the command for it is chosen. A tick is a
    miss when `expecting` (the motors are enabled and commands have been flowing) and the
    newest command does not answer the tick COMMAND_DELAY_TICKS before it.
    """

    def __init__(self) -> None:
        self.misses = 0
        self.last_miss_ns = 0  # stamp of the latest tick that was a miss (0: none)
        self.delay = math.nan  # [s] arrival of the newest command after its tick
        self.delay_max = math.nan  # [s] largest such delay seen
        self._ticks = deque(maxlen=RECENT_TICKS)  # stamps of the recent ticks, oldest first
        self._newest_ns = None  # stamp of the newest accepted command

    def command(self, stamp_ns: int, received_ns: int) -> None:
        """An accepted command answering the tick stamped `stamp_ns` arrived at `received_ns`."""
        if self._newest_ns is None or stamp_ns > self._newest_ns:
            self._newest_ns = stamp_ns
        if stamp_ns in self._ticks:  # a command without a tick of this run has no delay to speak of
            self.delay = (received_ns - stamp_ns) * 1e-9
            self.delay_max = self.delay if math.isnan(self.delay_max) else max(self.delay_max, self.delay)

    def tick(self, stamp_ns: int, expecting: bool) -> bool:
        """The tick stamped `stamp_ns` starts; returns True when it is a deadline miss."""
        due = self._ticks[-COMMAND_DELAY_TICKS] if len(self._ticks) >= COMMAND_DELAY_TICKS else None
        miss = bool(expecting and due is not None and self._newest_ns != due)
        if miss:
            self.misses += 1
            self.last_miss_ns = stamp_ns
        self._ticks.append(stamp_ns)
        return miss
