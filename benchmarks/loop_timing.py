"""Per-hop timing of the control loop on a running graph, seen from an observer node.

Used by benchmarks/control_latency.py --graph and benchmarks/soak.py. For every tick (a
motor_state stamp t_k) the observer notes when, after t_k, it received

    motor_state   the driver's hop (published at the tick, before the plant steps)
    mocap frame   the first mocap/pose stamped after t_k: the frame that decides the tip pose
                  (exposure after the tick plus the mocap latency; the simulated driver releases
                  each frame at its arrival time, which it stamps: the stamp -> here hop is how
                  late it comes, release and transport)
    tip_pose      the bridge's answer for the tick
    motor_command the controller's answer for the tick

A tick whose two frames around it are stamped more than 1.75 camera periods apart had a frame
lost at it (a mocap dropout or tracking gap, or a frame this observer did not receive;
`lost_frame_at`): the tick latency is also given without those ticks, and the late answers are
counted among them (benchmarks/mocap_timing_floor.py gives the floor the mocap alone sets). And from
driver_status the driver's own figures: deadline misses (the command answering tick k
was not there at tick k + 1) and the delay of the newest command at the driver (sampled with
each status that reports no new miss; its maximum since configure is exact). Receive times are
this node's ROS clock, the clock the stamps are taken on (one host).
"""

import math

import numpy as np

from tdcr_core.observation import DT


def _ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class LoopTiming:
    """Subscribes the loop's topics on `node` (in its namespace) and collects receive times."""

    def __init__(self, node, depth=100):
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        from tdcr_core.topics import DRIVER_STATUS, MOCAP_POSE, MOTOR_COMMAND, MOTOR_STATE, TIP_POSE
        from tdcr_msgs.msg import DriverStatus, MotorCommand, MotorState

        self.node = node
        self.recording = False
        self._clear()
        qos = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST, depth=depth)
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=depth)
        node.create_subscription(MotorState, MOTOR_STATE, lambda m: self._note(self.state, m), qos)
        node.create_subscription(PoseStamped, TIP_POSE, lambda m: self._note(self.pose, m), qos)
        node.create_subscription(MotorCommand, MOTOR_COMMAND, lambda m: self._note(self.command, m), qos)
        node.create_subscription(PoseStamped, MOCAP_POSE, self._on_frame, qos)
        node.create_subscription(DriverStatus, DRIVER_STATUS, self._on_status, reliable)

    def _now(self):
        return self.node.get_clock().now().nanoseconds

    def _note(self, table, msg):
        if self.recording:
            table.setdefault(_ns(msg.header), self._now())

    def _on_frame(self, msg):
        if self.recording:
            self.frames.append((_ns(msg.header), self._now()))

    def _on_status(self, msg):
        if not self.recording:
            return
        if self.misses_at_start is None:
            self.misses_at_start = msg.deadline_misses
        # The driver also publishes a status at every miss, so those statuses would over-sample the
        # late commands: the delay is sampled only where no miss happened since the previous status.
        previous, self.driver_status = self.driver_status, msg
        no_new_miss = previous is not None and msg.deadline_misses == previous.deadline_misses
        if no_new_miss and math.isfinite(msg.command_delay):
            self.driver_delays.append(msg.command_delay * 1e3)

    def _clear(self):
        self.state, self.pose, self.command = {}, {}, {}  # tick stamp -> receive time [ns]
        self.frames = []  # (stamp, receive time) of mocap frames
        self.driver_delays, self.driver_status, self.misses_at_start = [], None, None

    def start(self):
        """Record from now on, with every table empty."""
        self._clear()
        self.recording = True

    def answered_in_a_row(self):
        """How many of the latest recorded ticks in a row were answered within one period (the
        newest two aside, whose answers may be on their way)."""
        count = 0
        for t in sorted(self.state, reverse=True)[2:]:
            if t not in self.command or self.command[t] - t > DT * 1e9:
                break
            count += 1
        return count

    def stop(self):
        self.recording = False

    def summary(self):
        """Figures [ms] per hop: dict of name -> (count, p50, p99, max), plus misses and ticks."""
        ticks, lost_frame, hops = self._hops()
        figures = {name: _stats(values) for name, values in hops.items()}
        figures["driver: tick -> motor_command (sampled)"] = _stats(np.array(self.driver_delays))
        status = self.driver_status
        misses = None if status is None else int(status.deadline_misses - (self.misses_at_start or 0))
        late = [t for t in ticks if t not in self.command or self.command[t] - t > DT * 1e9]
        return {"ticks": len(ticks), "hops": figures, "deadline_misses": misses,
                "driver_delay_max_ms": None if status is None else status.command_delay_max * 1e3,
                "answers_after_next_tick_here": len(late), "ticks_lost_frame": len(lost_frame),
                "late_answers_lost_frame": sum(t in lost_frame for t in late)}

    def hop_samples(self):
        """Every tick's time [ms] per hop (the hops of `summary`, the driver's sample aside)."""
        return self._hops()[2]

    def _hops(self):
        ticks = np.array(sorted(self.state), np.int64)[1:-5]  # the edges may miss their answers
        frame_stamps = np.array([s for s, _ in self.frames], np.int64)
        frame_times = np.array([r for _, r in self.frames], np.int64)
        order = np.argsort(frame_stamps)
        frame_stamps, frame_times = frame_stamps[order], frame_times[order]
        hops = {"driver: tick -> motor_state": [], "mocap: tick -> deciding frame": [],
                "mocap: deciding frame, its stamp -> here": [], "bridge: deciding frame -> tip_pose": [],
                "controller: tip_pose -> motor_command": [],
                "tick -> tip_pose": [], "tick -> motor_command": []}
        period = np.median(np.diff(frame_stamps)) if len(frame_stamps) > 1 else math.inf
        lost_frame = set(ticks[lost_frame_at(frame_stamps, ticks, period)].tolist())
        for t in ticks:
            hops["driver: tick -> motor_state"].append(self.state[t] - t)
            i = np.searchsorted(frame_stamps, t)
            frame = frame_times[i] if i < len(frame_stamps) else None
            if frame is not None:
                hops["mocap: tick -> deciding frame"].append(frame - t)
                hops["mocap: deciding frame, its stamp -> here"].append(frame - frame_stamps[i])
            if t in self.pose:
                hops["tick -> tip_pose"].append(self.pose[t] - t)
                if frame is not None:
                    hops["bridge: deciding frame -> tip_pose"].append(self.pose[t] - frame)
                if t in self.command:
                    hops["controller: tip_pose -> motor_command"].append(self.command[t] - self.pose[t])
            if t in self.command:
                hops["tick -> motor_command"].append(self.command[t] - t)
        hops["tick -> motor_command, no frame lost at the tick"] = [
            self.command[t] - t for t in ticks if t in self.command and t not in lost_frame]
        return ticks, lost_frame, {name: np.array(values) * 1e-6 for name, values in hops.items()}


def lost_frame_at(frame_stamps, ticks, period):
    """Per tick (bool array): whether the mocap lost a frame at it (a dropout or a tracking gap), so
    that the first frame after the tick came a period later than the stream's pace. Frames are
    stamped one camera period apart give or take the mocap's jitter; two frames around a tick more
    than 1.75 periods apart have a lost one between them (with the simulated mocap's 1 ms jitter
    two frames in a row are that far apart 5 times in 10^6, two with one lost between them 93 % of the
    time). `frame_stamps` sorted, same unit as `ticks` and `period`; a tick with no frame before or
    after it counts as lost."""
    frame_stamps, ticks = np.asarray(frame_stamps), np.asarray(ticks)
    after = np.searchsorted(frame_stamps, ticks)
    inside = (after > 0) & (after < len(frame_stamps))
    lost = ~inside
    lost[inside] = frame_stamps[after[inside]] - frame_stamps[after[inside] - 1] > 1.75 * period
    return lost


def plot_exceedance(samples, path, title):
    """The share of ticks whose hop took longer than x [ms], per hop of `samples` (hop_samples), on a
    log scale down to one tick in the run: the tails the p99 and max figures summarise, against
    the deadline (the next tick, DT after the tick)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    smallest = 1.0
    for name, values in samples.items():
        if len(values):
            times = np.sort(values)
            share = 1.0 - np.arange(len(times)) / len(times)
            smallest = min(smallest, share[-1])
            ax.step(times, share, where="post", lw=1.6 if name.startswith("tick -> motor_command") else 1.0,
                    label=name)
    ax.axvline(DT * 1e3, color="k", ls="--", lw=1.0, label=f"the deadline: the next tick ({DT * 1e3:.0f} ms)")
    ax.set_yscale("log")
    ax.set_ylim(smallest / 2, 1.1)
    ax.set_xlim(0, None)
    ax.set_xlabel("time after the tick, or the hop's own time [ms]")
    ax.set_ylabel("share of ticks taking longer")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _stats(values):
    if len(values) == 0:
        return None
    return {"n": len(values), "p50": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def report(summary):
    """Lines of text for a LoopTiming summary."""
    lines = [f"  per hop over {summary['ticks']} ticks [ms]:            n      p50      p99      max"]
    for name, stats in summary["hops"].items():
        if stats is None:
            lines.append(f"    {name:<44} none")
        else:
            lines.append(f"    {name:<44} {stats['n']:6d} {stats['p50']:8.2f} {stats['p99']:8.2f} {stats['max']:8.2f}")
    misses = summary["deadline_misses"]
    share = f" ({100.0 * misses / max(summary['ticks'], 1):.2f} % of ticks)" if misses is not None else ""
    lines.append(f"  deadline misses at the driver: {misses}{share}; largest command delay at the driver since "
                 f"configure: {summary['driver_delay_max_ms']:.2f} ms" if misses is not None else
                 "  deadline misses at the driver: no driver_status received")
    lines.append("  ticks answered here later than the next tick (or never): "
                 f"{summary['answers_after_next_tick_here']}, of them {summary['late_answers_lost_frame']} "
                 f"came after a lost mocap frame ({summary['ticks_lost_frame']} ticks did)")
    return "\n".join(lines)
