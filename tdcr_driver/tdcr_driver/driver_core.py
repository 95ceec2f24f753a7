"""Safety logic of the driver, free of ROS: which velocity the motors get at each tick, and why.

The node feeds in what happens (commands, enable/disable, the set of command publishers,
backend failures) together with the monotonic time it happened, and asks `tick(now)` for the
velocity to apply. Every rule that can stop the motors lives here, so it is tested without a
ROS graph and without sleeping:

- motors move only while enabled, and only on a command received since the last enable;
- a command that is not 9 finite numbers is refused and stops the motors until a valid one
  arrives;
- every accepted command passes the zero-net-extension constraint again (defence in depth);
- no fresh command for more than `command_timeout` (receive time, not the stamp) stops them;
- commands of one publisher only are applied: the driver follows the sender (an id named by
  the command) that is in the graph while at most one publisher is live, and keeps following it
  until it leaves the graph or stops being live; a command from any other sender is never
  applied and stops the motors (the intruder is named) until at most one publisher is live;
- more than one live publisher of commands stops them until only one is left, and commands
  received during the conflict are discarded (publishers are counted, not node names: two
  processes started under one name conflict as well);
- a backend failure stops them until the next enable (latched: an operator re-activates);
- after shutdown they never move again.

Watchdog trips and the other transitions come back as `events` once per occurrence, not on
every tick, so the node can log them without flooding.
"""

from dataclasses import dataclass, field

import numpy as np

from tdcr_core.constraint import DEFAULT_MODE, MODES, apply_constraint
from tdcr_core.observation import N_MOTORS, U_MAX
from tdcr_core.topics import COMMAND_LIVELINESS_LEASE

# stop_reason values of tdcr_msgs/msg/DriverStatus.msg
RUNNING = ""
NOT_ENABLED = "not_enabled"
WATCHDOG = "watchdog"
BAD_COMMAND = "bad_command"
MULTIPLE_PUBLISHERS = "multiple_publishers"
BACKEND_ERROR = "backend_error"
SHUTDOWN = "shutdown"
STOP_REASONS = (RUNNING, NOT_ENABLED, WATCHDOG, BAD_COMMAND, MULTIPLE_PUBLISHERS, BACKEND_ERROR, SHUTDOWN)

# Why a command was refused.
WRONG_LENGTH = "wrong_length"
NOT_FINITE = "not_finite"

# Why a command was not applied although it was valid.
NOT_FOLLOWED = "not_followed"

DEFAULT_COMMAND_TIMEOUT = 0.1  # [s]


@dataclass(frozen=True)
class CommandResult:
    """Outcome of submitting one command."""

    accepted: bool
    error: str | None = None  # WRONG_LENGTH, NOT_FINITE or NOT_FOLLOWED when refused
    message: str = ""
    # max |u_constrained - u_received| [m/s]: > 0 means the sender did not constrain its command.
    correction: float = 0.0


@dataclass(frozen=True)
class Event:
    """A state change worth one log line: level is "info", "warn" or "error"."""

    level: str
    message: str


@dataclass(frozen=True)
class TickOutput:
    """What to apply at one tick."""

    velocity: np.ndarray  # (9,) [m/s]
    stopped: bool  # forced to zero by a safety rule
    stop_reason: str  # one of STOP_REASONS
    command_age: float  # age of the last accepted command [s], inf if none
    events: tuple = field(default=())


class DriverCore:
    """Decides the motor velocity at every tick from the commands and the safety rules."""

    def __init__(self, command_timeout=DEFAULT_COMMAND_TIMEOUT, u_max=U_MAX, constraint_mode=DEFAULT_MODE,
                 liveliness_lease=COMMAND_LIVELINESS_LEASE):
        if not 0 < command_timeout <= 1.0:
            raise ValueError(f"command_timeout must be in (0, 1] s, got {command_timeout}")
        if not 0 < liveliness_lease < float("inf"):
            raise ValueError(f"liveliness_lease must be positive and finite, got {liveliness_lease}")
        if not 0 < u_max <= U_MAX:
            raise ValueError(f"u_max must be in (0, {U_MAX:.6g}] m/s, got {u_max}")
        if constraint_mode not in MODES:
            raise ValueError(f"unknown constraint_mode {constraint_mode!r}; expected one of {MODES}")
        self.command_timeout = float(command_timeout)
        self.u_max = float(u_max)
        self.constraint_mode = constraint_mode
        self.liveliness_lease = float(liveliness_lease)
        self._enabled = False
        self._shut_down = False
        self._command = None  # last accepted, constrained command (9,)
        self._command_time = None  # its receive time [s]
        self._bad_command = None  # message of the latest refused command, until a valid one arrives
        self._endpoints = {}  # sender id -> node name, as the graph lists the publishers
        self._live = 0  # live publishers (liveliness)
        self._followed = None  # sender id of the publisher whose commands are applied
        self._followed_time = None  # receive time of its last command
        self._intruder = None  # name of a sender refused since the last single live publisher
        self._last_intruder = ""
        self._backend_error = None  # latched message
        self._conflict = False
        self._conflict_named = ()
        self._watchdog_tripped = False
        self._events = []
        self.refused_count = 0

    # inputs -------------------------------------------------------------------------------------
    def submit_command(self, velocity: np.ndarray, now: float, sender: str | None) -> CommandResult:
        """Check the sender, then validate, constrain and store one received command u (9,) [m/s] (receive
        time `now` [s]). `sender` is the sender id the command claims, None when it claims none."""
        refusal = self._check_sender(sender, now)
        if refusal is not None:
            return refusal
        try:
            values = np.asarray(velocity, dtype=float)
        except (TypeError, ValueError) as error:
            return self._refuse(WRONG_LENGTH, f"command is not a vector of {N_MOTORS} numbers: {error}")
        if values.shape != (N_MOTORS,):
            return self._refuse(WRONG_LENGTH, f"command must have {N_MOTORS} velocities, got shape {values.shape}")
        if not np.all(np.isfinite(values)):
            bad = [i for i in range(N_MOTORS) if not np.isfinite(values[i])]
            return self._refuse(NOT_FINITE, f"command has non-finite velocities at motors {bad}")
        constrained = apply_constraint(values, self.u_max, self.constraint_mode)
        if not np.all(np.isfinite(constrained)):  # defence in depth: never store what cannot be applied
            return self._refuse(NOT_FINITE, "command could not be constrained to finite velocities")
        if self._bad_command is not None:
            self._events.append(Event("info", "valid commands again after a refused command"))
            self._bad_command = None
        self._command = constrained
        self._command_time = float(now)
        return CommandResult(True, correction=float(np.max(np.abs(constrained - values))))

    def set_enabled(self, enabled: bool, now: float) -> None:
        """Enable or disable the motors. Enabling clears a latched backend error and forgets
        every earlier command: the motors start only on a command received after this call."""
        enabled = bool(enabled)
        if enabled and self._shut_down:
            raise RuntimeError("the driver was shut down; it cannot be enabled again")
        if enabled and not self._enabled:
            self._backend_error = None
            self._last_intruder = ""
            self._forget_command()
        self._enabled = enabled

    def set_command_publishers(self, endpoints: dict[str, str]) -> None:
        """The publishers of motor_command in the graph: {sender id: fully qualified node name}.
        A killed process's endpoint stays listed until DDS drops it; set_live_publishers counts
        the ones alive."""
        self._endpoints = dict(endpoints)
        if self._followed is not None and self._followed not in self._endpoints:
            self._unfollow("left the graph")
        self._update_conflict()

    def set_live_publishers(self, count: int, now: float) -> None:
        """How many matched publishers of motor_command are live (the subscription's liveliness
        events). When one stops being live and the followed one has been silent for the lease,
        it is the followed one that died: it is not followed any more."""
        count = int(count)
        lost = count < self._live
        self._live = count
        if self._followed is not None and (count == 0 or (
                lost and now - self._followed_time >= self.liveliness_lease)):
            self._unfollow("is not live")
        self._update_conflict()

    def _check_sender(self, sender, now):
        """None when the command comes from the followed publisher, else the refusal."""
        if sender is not None and sender == self._followed:
            self._followed_time = float(now)
            return None
        name = self._endpoints.get(sender) if sender is not None else None
        if self._followed is None and name is not None and self._live <= 1:
            self._followed, self._followed_time = sender, float(now)
            self._events.append(Event("info", f"following the motor_command publisher {name}"))
            return None
        if self._followed is None and name is not None:
            return CommandResult(False, NOT_FOLLOWED, f"{name} is one of {self._live} live publishers")
        if name is None:
            others = sorted(n for s, n in self._endpoints.items() if s != self._followed)
            name = (f"a sender claiming {sender}" if sender is not None else "a sender without a claim") + (
                f" (other publishers: {', '.join(others)})" if others else "")
        if self._intruder is None:
            followed = self._endpoints.get(self._followed, "none")
            self._events.append(Event("error", f"refused motor_command from {name}: the driver follows {followed}; "
                                               "motors stopped"))
            self._forget_command()
        self._intruder = self._last_intruder = name
        return CommandResult(False, NOT_FOLLOWED, f"not from the followed publisher: {name}")

    def _unfollow(self, why):
        self._events.append(Event("info", f"no longer following {self._endpoints.get(self._followed, 'its publisher')}"
                                          f": {why}"))
        self._followed = self._followed_time = None
        self._forget_command()

    def _update_conflict(self):
        was_conflict = self._conflict
        self._conflict = self._live > 1
        # Said again when the graph names more of them: liveliness may count a publisher first.
        if self._conflict and (not was_conflict or self.command_publishers != self._conflict_named):
            self._conflict_named = self.command_publishers
            self._events.append(Event("error", f"{self._live} live publishers of motor_command: "
                                               f"{', '.join(self._conflict_named) or 'not yet named'}"))
        if not self._conflict and (was_conflict or self._intruder is not None):
            # Commands received during the conflict may come from either node: discard them.
            self._intruder = None
            self._forget_command()
            self._events.append(Event("info", f"single command publisher again "
                                              f"({self._endpoints.get(self._followed, 'none followed yet')})"))

    def report_backend_error(self, message: str) -> None:
        """A backend call failed; the motors stay stopped until the next enable."""
        if self._backend_error is None:
            self._events.append(Event("error", f"backend error, motors stopped until re-activated: {message}"))
        self._backend_error = str(message)

    def shutdown(self) -> None:
        """Stop for good (node shutdown)."""
        self._shut_down = True
        self._enabled = False

    # state --------------------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        """Whether the motors are enabled (set_enabled)."""
        return self._enabled

    @property
    def command_publishers(self) -> tuple[str, ...]:
        """Node names of the publishers in the graph, sorted (live or not)."""
        return tuple(sorted(self._endpoints.values()))

    @property
    def endpoints(self) -> dict[str, str]:
        """{sender id: node name} of the publishers in the graph."""
        return dict(self._endpoints)

    @property
    def live_publishers(self) -> int:
        """Number of live motor_command publishers (set_live_publishers)."""
        return self._live

    @property
    def followed(self) -> str:
        """Node name of the followed publisher, "" when none."""
        return self._endpoints.get(self._followed, "") if self._followed is not None else ""

    @property
    def intruder(self) -> str:
        """The last sender whose commands were refused, "" when none since the last enable."""
        return self._last_intruder

    @property
    def backend_error(self) -> str | None:
        """The latched backend error message, None when there is none (cleared by the next enable)."""
        return self._backend_error

    def command_age(self, now: float) -> float:
        """Seconds [s] since the last accepted command was received, inf when there is none."""
        return float("inf") if self._command_time is None else float(now) - self._command_time

    # the decision -------------------------------------------------------------------------------
    def tick(self, now: float) -> TickOutput:
        """Velocity (9,) [m/s] to apply at time `now` [s], and the reason when it is forced to zero."""
        age = self.command_age(now)
        reason = self._stop_reason(age)
        self._update_watchdog(reason, age)
        events, self._events = tuple(self._events), []
        if reason != RUNNING:
            return TickOutput(np.zeros(N_MOTORS), True, reason, age, events)
        return TickOutput(self._command.copy(), False, RUNNING, age, events)

    def _stop_reason(self, age):
        if self._shut_down:
            return SHUTDOWN
        if self._backend_error is not None:
            return BACKEND_ERROR
        if not self._enabled:
            return NOT_ENABLED
        if self._conflict or self._intruder is not None:
            return MULTIPLE_PUBLISHERS
        if self._bad_command is not None:
            return BAD_COMMAND
        if self._command is None or age > self.command_timeout:
            return WATCHDOG
        return RUNNING

    def _update_watchdog(self, reason, age):
        # Reported once when commands that were flowing stop, and once when they resume;
        # "no command yet after enabling" is a stop reason but not a trip.
        tripped = reason == WATCHDOG and self._command is not None
        if tripped and not self._watchdog_tripped:
            self._events.append(Event(
                "warn", f"watchdog: no command for {age * 1e3:.0f} ms (> {self.command_timeout * 1e3:.0f} ms), "
                "motors stopped"))
        elif reason == RUNNING and self._watchdog_tripped:
            self._events.append(Event("info", "watchdog: commands resumed"))
        if tripped or reason == RUNNING:
            self._watchdog_tripped = tripped

    def _refuse(self, code, message):
        self.refused_count += 1
        self._bad_command = message
        self._forget_command()
        return CommandResult(False, code, message)

    def _forget_command(self):
        self._command = None
        self._command_time = None
        self._watchdog_tripped = False


class PeriodicSchedule:
    """Deadlines on an absolute grid start + k * period, so the rate does not drift.

    A tick that runs late is followed immediately by the next one; when a whole period or
    more was lost, the missed deadlines are skipped (counted in `skipped`) instead of run
    back to back.
    """

    def __init__(self, period, start):
        if not period > 0:
            raise ValueError(f"period must be positive, got {period}")
        self.period = float(period)
        self.deadline = float(start)
        self.skipped = 0

    def advance(self, now: float) -> float:
        """Move to the next deadline after the tick that just ran; returns it."""
        self.deadline += self.period
        behind = now - self.deadline
        if behind >= self.period:
            missed = int(behind // self.period)
            self.skipped += missed
            self.deadline += missed * self.period
        return self.deadline


class TickTiming:
    """How late the ticks start against their deadlines, over the whole run: exact count and
    maximum, percentiles from fixed histograms (BIN wide up to SPAN, beyond it one overflow bin
    whose percentile reads as SPAN), so a stall early in a long run is still in the summary."""

    BIN = 1e-4  # [s]
    SPAN = 2.0  # [s]

    def __init__(self):
        bins = int(round(self.SPAN / self.BIN)) + 1
        self._lateness = np.zeros(bins, np.int64)
        self._period_error = np.zeros(bins, np.int64)
        self._lateness_max = -np.inf
        self._period_error_max = 0.0
        self._last_start = None
        self.ticks = 0

    def record(self, start: float, deadline: float, period: float) -> None:
        """One tick that started at `start` [s] for `deadline` [s], on a grid of `period` [s]."""
        lateness = start - deadline
        self._lateness[self._bin(lateness)] += 1
        self._lateness_max = max(self._lateness_max, lateness)
        if self._last_start is not None:
            error = abs(start - self._last_start - period)
            self._period_error[self._bin(error)] += 1
            self._period_error_max = max(self._period_error_max, error)
        self._last_start = start
        self.ticks += 1

    def _bin(self, value):
        return min(max(int(value / self.BIN), 0), len(self._lateness) - 1)

    def _percentile(self, histogram, q):
        rank = np.searchsorted(np.cumsum(histogram), q / 100.0 * histogram.sum())
        return float(min(rank * self.BIN, self.SPAN))

    def summary(self) -> dict[str, float] | None:
        """Percentiles [s] of lateness and of the period error |t_k - t_{k-1} - period|, and
        the maxima, over every tick recorded; None before two ticks."""
        if self.ticks < 2:
            return None
        return {
            "ticks": self.ticks,
            "lateness_p50": self._percentile(self._lateness, 50),
            "lateness_p99": self._percentile(self._lateness, 99),
            "lateness_max": float(self._lateness_max),
            "period_error_p50": self._percentile(self._period_error, 50),
            "period_error_p99": self._percentile(self._period_error, 99),
            "period_error_max": float(self._period_error_max),
        }
