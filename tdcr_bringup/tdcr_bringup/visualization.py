"""What the visualizer node and the demo draw, without ROS: backbone shapes, traces, the animation.

    points = pcc_backbone(l)                 # (3 * n + 1, 3) PCC backbone from motor lengths l (9,)
    trace = Trace(max_points=1500); trace.add(p)
    write_animation(frames, reference, tip, "robot.gif")

The simulated robot's true body chain comes from the driver (`backbone`, from the MuJoCo plant);
a real robot has none, so its shape is the PCC estimate from the motor lengths
(tdcr_core.pcc), the model the Jacobian baselines use.
"""

from collections import deque
from itertools import islice
from pathlib import Path

import numpy as np

from tdcr_core import pcc

POINTS_PER_SECTION = 8
_LAST = 1e-12  # [m] length of the sections beyond the one being sampled (PCCGeometry wants > 0)


def pcc_backbone(lengths, geometry=None, points_per_section=POINTS_PER_SECTION):
    """Points (3 * points_per_section + 1, 3) [m] along the PCC backbone of motor lengths l (9,),
    base first, tip last, in tdcr_base.

    A point at fraction s of section k is the tip of the robot cut there: section k with its
    bending vector and length scaled by s, the sections after it straight and of zero length."""
    g = geometry if geometry is not None else pcc.nominal_geometry()
    q = pcc.configuration_from_lengths(np.asarray(lengths, float)).reshape(pcc.N_SECTIONS, 2)
    points = [np.zeros(3)]
    for k in range(pcc.N_SECTIONS):
        for s in np.arange(1, points_per_section + 1) / points_per_section:
            cut_q = np.zeros((pcc.N_SECTIONS, 2))
            cut_q[:k] = q[:k]
            cut_q[k] = s * q[k]
            cut_lengths = [*g.section_lengths[:k], s * g.section_lengths[k]] + [_LAST] * (pcc.N_SECTIONS - k - 1)
            cut = pcc.PCCGeometry(tuple(cut_lengths), g.routing_radius, g.tendon_angles)
            position, _ = pcc.forward_kinematics_configuration(cut_q.reshape(-1), cut)
            points.append(position)
    return np.array(points)


class Trace:
    """The newest `max_points` positions, a new one kept only `min_spacing` [m] from the last kept.

    `kept` counts every position kept since the trace was made (clear() does not reset it), so a
    reader that saw the trace at count c finds the positions added since in newest(kept - c)."""

    def __init__(self, max_points=1500, min_spacing=0.0):
        self.min_spacing = float(min_spacing)
        self.max_points = int(max_points)
        self.kept = 0
        self._points = deque(maxlen=self.max_points)

    def add(self, position):
        """Keep position (3,) [m]; False when it is not finite or too close to the last kept one."""
        position = np.asarray(position, float)
        if not np.all(np.isfinite(position)):
            return False
        if self._points and np.linalg.norm(position - self._points[-1]) < self.min_spacing:
            return False
        self._points.append(position)
        self.kept += 1
        return True

    def clear(self):
        """Forget every kept position."""
        self._points.clear()

    def points(self):
        """(n, 3) oldest first."""
        return np.array(self._points).reshape(-1, 3)

    def newest(self, count):
        """(min(count, n), 3): the newest `count` positions, oldest first."""
        newest = list(islice(reversed(self._points), max(int(count), 0)))
        return np.array(newest[::-1]).reshape(-1, 3)

    def __len__(self):
        return len(self._points)


def _writer(path, fps):
    from matplotlib import animation

    if Path(path).suffix.lower() == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise RuntimeError("an .mp4 animation needs ffmpeg on the PATH; write a .gif instead")
        return animation.FFMpegWriter(fps=fps)
    return animation.PillowWriter(fps=fps)


def draw_frame(ax, backbone, reference, tip, title=""):
    """One frame on a 3D axis: backbone (n, 3), reference path (m, 3) and tip trace (k, 3), in mm."""
    ax.cla()
    b, r, t = (1e3 * np.asarray(a, float).reshape(-1, 3) for a in (backbone, reference, tip))
    if len(r):
        ax.plot(r[:, 0], r[:, 1], r[:, 2], "k--", lw=0.8, label="reference")
    if len(t):
        ax.plot(t[:, 0], t[:, 1], t[:, 2], "C3", lw=1.2, label="tip")
    ax.plot(b[:, 0], b[:, 1], b[:, 2], "-", color="C0", lw=3, solid_capstyle="round", label="backbone")
    ax.scatter(*b[-1], color="C0", s=25)
    reach = 1e3 * pcc.nominal_geometry().total_length
    ax.set_xlim(-0.45 * reach, 0.45 * reach)
    ax.set_ylim(-0.45 * reach, 0.45 * reach)
    ax.set_zlim(0, 1.05 * reach)
    ax.set_box_aspect((0.9, 0.9, 1.05))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)


def write_animation(times, backbones, reference, tips, path, fps=10, still=None, title=""):
    """Animate backbones[i] (n, 3) at times[i] [s] with the whole reference path (m, 3) and the tip
    trace up to each frame (tips: (times (k,), positions (k, 3))). Writes a GIF (matplotlib's
    PillowWriter) or, for an .mp4 path, an MP4 (ffmpeg); `still`: also save the last frame as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    tip_times, tip_points = np.asarray(tips[0], float), np.asarray(tips[1], float).reshape(-1, 3)
    fig = plt.figure(figsize=(5, 5), dpi=90)
    ax = fig.add_subplot(projection="3d")

    def frame(i):
        draw_frame(ax, backbones[i], reference, tip_points[tip_times <= times[i]],
                   f"{title}  t = {times[i] - times[0]:.1f} s".strip())

    writer = _writer(path, fps)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    animation.FuncAnimation(fig, frame, frames=len(times)).save(str(path), writer=writer)
    if still is not None:
        frame(len(times) - 1)
        fig.savefig(still)
    plt.close(fig)
    return Path(path)


class VisualizerState:
    """What the visualizer node shows, fed from its subscriptions (times in seconds, any clock).

    The backbone is the driver's true body chain while it is fresher than `backbone_timeout`
    (simulated robot), otherwise the PCC shape of the newest motor lengths (real robot)."""

    def __init__(self, trace_points, backbone_timeout, geometry=None):
        self.backbone_timeout = float(backbone_timeout)
        self.geometry = geometry
        self.tip_trace = Trace(trace_points)
        self.reference_trace = Trace(trace_points)
        self.window = np.zeros((0, 3))
        self._body = None  # (receive time, points (n, 3))
        self._lengths = None

    def on_backbone(self, now, points):
        """The plant's backbone points (n, 3) [m] received at `now` [s]; fewer than two or non-finite are ignored."""
        points = np.asarray(points, float).reshape(-1, 3)
        if len(points) >= 2 and np.all(np.isfinite(points)):
            self._body = (float(now), points)

    def on_motor_state(self, lengths):
        """The newest motor lengths (9,) [m], for the PCC backbone; non-finite ones are ignored."""
        lengths = np.asarray(lengths, float)
        if lengths.shape == (9,) and np.all(np.isfinite(lengths)):
            self._lengths = lengths

    def on_tip(self, position):
        """A measured tip position (3,) [m]: it joins the tip trace."""
        self.tip_trace.add(position)

    def on_reference(self, positions):
        """A reference window's positions (N_f, 3): its first pose joins the reference trace."""
        positions = np.asarray(positions, float).reshape(-1, 3)
        self.window = positions
        if len(positions):
            self.reference_trace.add(positions[0])

    def backbone(self, now):
        """(points (n, 3), source) with source "plant" or "pcc"; (None, None) before any input."""
        if self._body is not None and now - self._body[0] <= self.backbone_timeout:
            return self._body[1], "plant"
        if self._lengths is not None:
            return pcc_backbone(self._lengths, self.geometry), "pcc"
        return None, None
