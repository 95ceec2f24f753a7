"""The tick logic and safety rules every controller node shares (no rclpy; the nodes are thin).

A ControllerLoop wraps one controller core (reset() / step(o, ref_window) -> u) and turns the
graph's messages into exactly one command per motor_state tick:

- a tick (motor_state stamp T) is answered once the tip_pose stamped T has arrived (which may be
  after the next tick's motor_state): u = core.step(o_T, r) with the reference window stamped T
  (or the newest earlier one, if not older than reference_timeout); the command is stamped T;
- if the bridge says the tick has no tip pose (tip_pose_stale), or its tip_pose does not come
  within pose_timeout (or a later tick's pose comes first), the tick is answered with zero
  velocity and the loop holds (ControllerStatus.STATE_HOLD, reason "tip_pose stale ...");
- if motor_state itself stops for input_timeout, zero velocity is sent every check until ticks
  come back (the driver's watchdog stops the motors as well);
- a tick whose tip_pose was refused where it was converted (a frame other than tdcr_base, an
  unusable quaternion) is answered with zero and the loop holds with that reason; so is every
  tick while more than one publisher of reference is live, a tick whose reference window
  the robot cannot follow (beyond its reach or its speed, trajectories.PathLimits), and one
  whose window's poses are not DT apart;
- motion only after enable(); a non-finite command (or an error of the core) and a tip outside
  the configured workspace are faults: zero velocity until the controller is enabled again;
- a core never continues from a state that missed ticks: on a tick answered with zero, a core
  with `hold(l, v)` takes the tick in (the neural core does, with its model's predicted tip
  pose); other cores, and every core after a fault or a motor_state gap, are reset first.

Times: `now` is the node's clock [s] when a message arrived or a check ran; stamps identify
ticks only (they are compared for equality and order, never against `now`).
"""

from dataclasses import dataclass, field

import numpy as np

from tdcr_core.observation import DT, N_MOTORS, POSE_DIM, make_observation, rotation_error
from tdcr_core.trajectories import PathLimits

STATE_IDLE, STATE_RUNNING, STATE_HOLD, STATE_FAULT = 0, 1, 2, 3  # as tdcr_msgs/ControllerStatus
WORKSPACE_SHAPES = ("cylinder", "box")
KEEP = 4  # reference windows and early poses kept, in ticks
STALE_FROM_BRIDGE = "tip_pose stale: the bridge has no pose for the tick"
DT_TOLERANCE = 1e-12  # [s] a window's dt differs from DT by float rounding at most, or it is refused
# The neural core's model watch (tdcr_controller.neural): the tip MISMATCH_LIMIT [m] from the
# dynamics model's one-step prediction on MISMATCH_TICKS ticks in a row is a controller error.
MISMATCH_LIMIT = 0.003
MISMATCH_TICKS = 3


@dataclass(frozen=True)
class Workspace:
    """Where the tip may be [m, tdcr_base]: a vertical cylinder (centre xy, radius, z range) or a box."""

    shape: str = "cylinder"
    center: tuple = (0.0, 0.0)  # cylinder axis (x, y)
    radius: float = 0.25
    z_min: float = 0.3
    z_max: float = 0.9
    box_min: tuple = (-0.25, -0.25, 0.3)
    box_max: tuple = (0.25, 0.25, 0.9)

    def __post_init__(self):
        if self.shape not in WORKSPACE_SHAPES:
            raise ValueError(f"workspace shape must be one of {WORKSPACE_SHAPES}, got {self.shape!r}")
        if self.shape == "cylinder" and not (self.radius > 0 and self.z_max > self.z_min and len(self.center) == 2):
            raise ValueError("cylinder workspace needs radius > 0, z_max > z_min and a 2-element center")
        if self.shape == "box" and not (len(self.box_min) == len(self.box_max) == 3
                                        and np.all(np.asarray(self.box_max) > np.asarray(self.box_min))):
            raise ValueError("box workspace needs 3-element box_min < box_max")

    def contains(self, p) -> bool:
        """True when the tip position p (3,) [m, tdcr_base] is inside."""
        p = np.asarray(p, float)
        if self.shape == "box":
            return bool(np.all(p >= self.box_min) and np.all(p <= self.box_max))
        return bool(np.hypot(p[0] - self.center[0], p[1] - self.center[1]) <= self.radius
                    and self.z_min <= p[2] <= self.z_max)

    def describe(self) -> str:
        """The workspace in words, for log lines and fault reasons."""
        if self.shape == "box":
            return f"box {tuple(self.box_min)} .. {tuple(self.box_max)} m"
        return f"cylinder r {self.radius} m about {tuple(self.center)}, z {self.z_min} .. {self.z_max} m"


@dataclass(frozen=True)
class LoopConfig:
    """The loop's timeouts, workspace and path limits (the defaults of the controllers' parameters)."""

    pose_timeout: float = 0.05  # [s] wait for a tick's tip_pose before answering it with zero (> the
    #                              bridge's decision_timeout, so a pose the bridge still sends is used)
    input_timeout: float = 0.1  # [s] no motor_state for this long: zero velocity, hold
    reference_timeout: float = 0.1  # [s] a reference window older than this (by stamp) is stale
    workspace: Workspace = Workspace()
    path_limits: PathLimits = field(default_factory=PathLimits)  # what a reference window may ask

    def __post_init__(self):
        for name in ("pose_timeout", "input_timeout", "reference_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")


class TrackingError:
    """A measured tip pose against the target it was sent to, computed when first asked for: the
    node publishes the command before it builds the status that reports this (NaN when unknown)."""

    def __init__(self, position=None, rotvec=None, target=None):
        self._pose = None if target is None else (position, rotvec, target)
        self._values = (float("nan"), float("nan")) if target is None else None

    def values(self) -> tuple[float, float]:
        """(position error [m], rotation error [rad])."""
        if self._values is None:
            position, rotvec, target = self._pose
            self._values = (float(np.linalg.norm(position - target[:3])),
                            float(rotation_error(rotvec, target[3:])[0]))
        return self._values


@dataclass
class Output:
    """One command to publish and the status that goes with it."""

    command: np.ndarray  # (9,) [m/s]
    stamp: float | None  # the tick answered (its motor_state stamp), None for a command between ticks
    state: int
    active: bool
    reason: str
    tracking: TrackingError

    @property
    def position_error(self) -> float:
        """[m], NaN when unknown."""
        return self.tracking.values()[0]

    @property
    def rotation_error(self) -> float:
        """[rad], NaN when unknown."""
        return self.tracking.values()[1]


class ControllerLoop:
    """One controller core on the graph's messages: one command per tick, the safety rules above."""

    def __init__(self, core, config: LoopConfig = LoopConfig()):
        self.core = core
        self.config = config
        self.enabled = False
        self.state = STATE_IDLE
        self.reason = "not enabled"
        self._pending = []  # (stamp, received, l, v) of the ticks not answered yet, oldest first
        self._poses = {}  # stamp -> (p, rotvec) of poses whose tick is not answered yet
        self._windows = []  # (stamp, window or None, why it was refused) newest last, a few ticks deep
        self._reference_conflict = ""  # why references are not used: more than one live publisher
        self._last_state_time = None
        self._last_tick = -np.inf  # newest motor_state stamp taken in
        self._target = None  # r[0] of the last answered tick: the target of the next measurement
        self._tracking = TrackingError()  # of the last tick answered from its pose
        self._needs_reset = True

    # ---------------------------------------------------------------- commands from the operator
    def enable(self) -> tuple[bool, str]:
        """Start moving (also clears a fault). Returns (accepted, message)."""
        self.enabled = True
        self._needs_reset = True
        self._set(STATE_RUNNING, "")
        return True, "enabled"

    def disable(self, reason: str = "disabled") -> tuple[bool, str]:
        """Stop moving: zero velocity from the next answer on. Returns (accepted, message)."""
        self.enabled = False
        self._set(STATE_IDLE, reason)
        return True, reason

    # ---------------------------------------------------------------- inputs
    def on_reference(self, stamp: float, window, dt: float = DT) -> None:
        """A reference window stamped with its tick, poses dt apart. A window the loop cannot use
        is kept as refused, so its tick holds with the reason instead of using an older window:
        poses not DT apart (the cores read the window as DT apart: the Jacobian's feed-forward
        velocity, the policy's preview) or a path the robot cannot follow.
        ValueError for a window that is not (n, 6)."""
        window = np.asarray(window, float)
        if window.ndim != 2 or window.shape[1] != POSE_DIM or window.shape[0] == 0:
            raise ValueError(f"reference window must have shape (n, {POSE_DIM}), got {window.shape}")
        if not abs(dt - DT) <= DT_TOLERANCE:
            entry = (stamp, None, f"reference refused: poses {dt:g} s apart, the control period DT is {DT:g} s")
        else:
            violation = self.config.path_limits.violation(DT * np.arange(len(window)), window[:, :3])
            entry = (stamp, window, "") if violation is None else (
                stamp, None, f"reference refused: poses[{violation[0]}] {violation[1]}")
        self._windows = [w for w in self._windows if w[0] < stamp][-KEEP:] + [entry]

    def set_reference_publishers(self, count: int, names=()) -> None:
        """How many publishers of reference are live (and their names, where known): more than one
        holds every tick until one is left, and the windows received until then are dropped."""
        if count > 1:
            self._reference_conflict = (f"reference has {count} live publishers"
                                        f"{' (' + ', '.join(names) + ')' if names else ''}: which one to follow "
                                        "is unknown")
            self._windows = []
        else:
            self._reference_conflict = ""

    def on_motor_state(self, stamp: float, position, velocity, now: float) -> list[Output]:
        """A new tick; returns the Outputs it completes (its answer, if its pose came first)."""
        if stamp <= self._last_tick and not self._tick_order_lapsed(now):
            return []  # a repeated or out-of-order tick, answered or not: each tick is answered once
        self._last_tick = stamp
        self._last_state_time = now
        self._pending.append((stamp, now, np.asarray(position, float), np.asarray(velocity, float)))
        if stamp in self._poses:
            return self._complete(stamp)
        return []

    def _tick_order_lapsed(self, now):
        """No tick accepted for input_timeout: the order starts again from the next tick, so that one
        tick stamped far ahead (or a driver whose clock restarted) cannot block every later one."""
        return self._last_state_time is not None and now - self._last_state_time > self.config.input_timeout

    def on_tip_pose(self, stamp: float, position, rotvec, now: float) -> list[Output]:
        """Returns the Outputs this pose completes: zero for older ticks that never got a pose,
        then the answer of its own tick (zero, holding with the reason, when `position` is a
        reason string instead of a pose)."""
        self._poses[stamp] = position if isinstance(position, str) else (np.asarray(position, float),
                                                                         np.asarray(rotvec, float))
        # Keep the oldest few not older than the oldest waiting tick: poses stamped ahead (early, or
        # far in the future) must not push out the pose of a tick that is waiting for it.
        oldest = self._pending[0][0] if self._pending else -np.inf
        self._poses = dict(sorted(item for item in self._poses.items() if item[0] >= oldest)[:KEEP])
        if stamp in self._poses and any(tick[0] == stamp for tick in self._pending):
            return self._complete(stamp)
        return []

    def on_refused_tip_pose(self, stamp: float, reason: str, now: float) -> list[Output]:
        """The tip_pose of tick `stamp` came but cannot be used (`reason`): that tick is answered
        with zero and the loop holds, saying why. Returns the Outputs it completes."""
        return self.on_tip_pose(stamp, f"tip_pose refused: {reason}", None, now)

    def on_stale_tip_pose(self, stamp: float, now: float) -> list[Output]:
        """The bridge decided that tick `stamp` has no tip pose: that tick is answered with zero now,
        as the in-process rollout answers a stale tick, and the loop holds. Returns the Outputs it
        completes."""
        return self.on_tip_pose(stamp, STALE_FROM_BRIDGE, None, now)

    def check(self, now: float) -> list[Output]:
        """Periodic timeouts; returns the Outputs to send now."""
        outputs = []
        while self._pending and now - self._pending[0][1] > self.config.pose_timeout:
            tick = self._pending.pop(0)
            outputs.append(self._hold(f"tip_pose stale: no pose within {self.config.pose_timeout:.3f} s "
                                      "of the tick", tick[0], tick))
        if self._last_state_time is None or now - self._last_state_time > self.config.input_timeout:
            age = "never received" if self._last_state_time is None else f"{now - self._last_state_time:.3f} s old"
            if self.enabled and self.state != STATE_FAULT:
                self._set(STATE_HOLD, f"motor_state stale ({age})")
                self._needs_reset = True
            outputs.append(self._output(np.zeros(N_MOTORS), None))
        return outputs

    # ---------------------------------------------------------------- the tick
    def _complete(self, stamp):
        outputs = []
        while self._pending[0][0] < stamp:  # poses arrive in tick order: these will never get one
            tick = self._pending.pop(0)
            outputs.append(self._hold("tip_pose stale: no pose for a tick", tick[0], tick))
        outputs.append(self._answer(self._pending.pop(0)))
        return outputs

    def _answer(self, tick):
        stamp, _, lengths, velocities = tick
        pose = self._poses.pop(stamp)
        self._poses = {s: later for s, later in self._poses.items() if s > stamp}
        if isinstance(pose, str):  # refused where it was converted, or none: the reason
            self._target = None
            return self._hold(pose, stamp, tick)
        p, rotvec = pose
        if self._target is not None:
            self._tracking = TrackingError(p, rotvec, self._target)
        window, refused = self._window_for(stamp)
        self._target = None if window is None else window[0]
        if not self.enabled or self.state == STATE_FAULT:
            return self._output(np.zeros(N_MOTORS), stamp)
        if not self.config.workspace.contains(p):
            return self._fault(f"tip at {np.round(1e3 * p, 1).tolist()} mm is outside the workspace "
                               f"({self.config.workspace.describe()})", stamp)
        if self._reference_conflict or refused:
            return self._hold(self._reference_conflict or refused, stamp, tick)
        if window is None:
            return self._hold(f"reference stale: no window within {self.config.reference_timeout:.3f} s",
                              stamp, tick)
        if self._needs_reset:
            self.core.reset()
            self._needs_reset = False
        try:
            u = np.asarray(self.core.step(make_observation(lengths, velocities, p, rotvec), window), float)
        except (ValueError, RuntimeError) as error:
            return self._fault(f"controller error: {error}", stamp)
        if u.shape != (N_MOTORS,) or not np.all(np.isfinite(u)):
            return self._fault("controller produced a non-finite command", stamp)
        self._set(STATE_RUNNING, self._core_note())
        return self._output(u, stamp)

    def _window_for(self, stamp):
        """(window, "") for the tick, (None, why) for a refused one, (None, "") when none is fresh."""
        earlier = [entry for entry in self._windows if entry[0] <= stamp]
        if not earlier or stamp - earlier[-1][0] > self.config.reference_timeout:
            return None, ""
        return earlier[-1][1], earlier[-1][2]

    def _core_note(self):
        if getattr(self.core, "ready", True):
            return ""
        return f"warming up the dynamics model ({self.core.ticks_observed}/{self.core.n_warmup} ticks)"

    def _hold(self, reason, stamp, tick=None):
        """Zero velocity for a tick the core did not answer. A core with hold(l, v) takes the tick
        in (its state stays consistent with what was sent); any other core is reset before the
        next answer."""
        if self.enabled and self.state != STATE_FAULT:
            self._set(STATE_HOLD, reason)
            if tick is not None and hasattr(self.core, "hold") and not self._needs_reset:
                try:
                    self.core.hold(tick[2], tick[3])
                except (ValueError, RuntimeError) as error:
                    return self._fault(f"controller error: {error}", stamp)
            else:
                self._needs_reset = True
        return self._output(np.zeros(N_MOTORS), stamp)

    def _fault(self, reason, stamp):
        self._set(STATE_FAULT, reason)
        self._needs_reset = True
        return self._output(np.zeros(N_MOTORS), stamp)

    def _set(self, state, reason):
        self.state, self.reason = state, reason

    def _output(self, command, stamp):
        active = self.enabled and self.state == STATE_RUNNING and bool(np.any(command != 0))
        return Output(command, stamp, self.state, active, self.reason, self._tracking)
