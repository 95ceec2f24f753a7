"""Reference trajectories of the tip: the paper's test shapes, data-collection paths, CSV files.

Every trajectory starts at rest at the straight pose (tip at (0, 0, L), L = total length of the
nominal geometry), approaches the start of its path along a minimum-jerk line, settles there
for `SETTLE_TIME`, then runs along the path at constant speed (with short raised-cosine speed
ramps at both ends) and holds its final pose. `Trajectory.tracking_start` is the time the path
itself begins, so evaluations can leave the approach out.

Test shapes (paper, "Experiments"): the letters "R", "O", "B", "T" and a straight line "line"
(the paper's "--") drawn in the horizontal plane z = `DEFAULT_HEIGHT`, `DEFAULT_SIZE` tall,
centred at `DEFAULT_CENTER`. The centre sits off the backbone axis so the whole letter is
reached by a mildly S-corrected C-shaped robot (5-9 mm of tendon travel): a plane far below
the straight tip needs strongly S-shaped sections whose tendon forces exceed the simulated
motors' stall force (docs/baselines.md). Speed factor 1.0 is `BASE_SPEED` = 23 mm/s
along the path (the paper's 1.0x); 1.7 and 2.5 give about 39 and 58 mm/s.

Orientation model (all task-space paths): the tip orientation is that of one constant-
curvature arc of the robot's total length over the same horizontal offset: tilted away from
the axis by the angle theta with L (1 - cos theta) / theta = horizontal distance, about the
horizontal axis perpendicular to the offset (no twist). It is smooth, depends on the position
only (closed paths close in orientation too) and is reachable by the 3-section robot, which
corrects the height with an S-shaped curvature split. The "random" paths are drawn in PCC
configuration space instead, so their orientation is the PCC pose itself.

Data-collection paths: "structured" (one of STRUCTURED_FAMILIES, drawn from the seed, or
the family's name directly) and "random" (a smooth random walk of the three sections'
bending vectors). Both are seeded and vary their height as well.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from tdcr_core import pcc
from tdcr_core.observation import DT, N_F, N_MOTORS, POSE_DIM, U_MAX, quat_to_rotvec, rotvec_to_quat

BASE_SPEED = 0.023  # [m/s] path speed at speed factor 1.0 (paper: "1.0x, around 23 mm/s")
TEST_SHAPES = ("R", "O", "B", "T", "line")
STRUCTURED_FAMILIES = ("circle", "lissajous", "spiral", "star", "wave", "polygon")
DEFAULT_HEIGHT = 0.76  # [m] plane of the test shapes
DEFAULT_CENTER = (0.05, 0.0)  # [m] centre of the test shapes in that plane
DEFAULT_SIZE = 0.08  # [m] letter height, circle diameter, line length
SETTLE_TIME = 1.0  # [s] hold at the path's start after the approach
RAMP_TIME = 0.5  # [s] raised-cosine speed ramp at the start and end of a path
MIN_APPROACH_TIME = 2.0  # [s]
TABLE_DT = 0.01  # [s] spacing of the stored samples (interpolated in between)
_PATH_STEP = 5e-4  # [m] spacing of the points that discretise a path
CSV_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
WINDOW_CHUNK = 250  # windows sampled together on the tick grid (a sample() call costs ~100 us)
MAX_DURATION = 3600.0  # [s] longest path: a CSV time beyond it is a unit or export error (a stamp, ms)


class Trajectory:
    """A tip pose reference: poses (N, 6) = [p (m), rotation vector (rad)] at times (N,) [s].

    Positions are interpolated linearly, rotations by slerp; before the first and after the
    last time the end poses are held.
    """

    def __init__(self, times, poses, name="custom", tracking_start=0.0):
        times = np.asarray(times, float)
        poses = np.asarray(poses, float)
        if times.ndim != 1 or times.size == 0:
            raise ValueError("times must be a non-empty 1-D array")
        if poses.shape != (times.size, POSE_DIM):
            raise ValueError(f"poses must have shape ({times.size}, {POSE_DIM}), got {poses.shape}")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(poses))):
            raise ValueError("times and poses must be finite")
        if np.any(np.diff(times) <= 0):
            raise ValueError("times must be strictly increasing")
        self.name = name
        self.times = times
        self.poses = poses
        self.tracking_start = float(tracking_start)
        quats = rotvec_to_quat(poses[:, 3:]).reshape(-1, 4)
        # Same hemisphere as the predecessor, so each slerp takes the short way.
        signs = np.cumprod(np.concatenate([[1.0], np.sign(np.sum(quats[1:] * quats[:-1], axis=1) + 1e-300)]))
        self._quats = quats * signs[:, None]
        self._windows = (None, 0, ())  # (n_f, dt), first tick, windows of the ticks from it

    @property
    def duration(self) -> float:
        """Time of the last pose [s]; the trajectory holds that pose afterwards."""
        return float(self.times[-1])

    def sample(self, t: float | np.ndarray) -> np.ndarray:
        """Poses at times t (scalar or array): shape t.shape + (6,)."""
        t = np.asarray(t, float)
        flat = np.clip(t.reshape(-1), self.times[0], self.times[-1])
        if self.times.size == 1:
            return np.repeat(self.poses, flat.size, axis=0).reshape(t.shape + (POSE_DIM,))
        upper = np.clip(np.searchsorted(self.times, flat, side="right"), 1, self.times.size - 1)
        lower = upper - 1
        weight = ((flat - self.times[lower]) / (self.times[upper] - self.times[lower]))[:, None]
        position = (1 - weight) * self.poses[lower, :3] + weight * self.poses[upper, :3]
        q0, q1 = self._quats[lower], self._quats[upper]
        angle = np.arccos(np.clip(np.sum(q0 * q1, axis=1, keepdims=True), -1.0, 1.0))
        sin = np.sin(angle)
        tiny = sin < 1e-9  # (nearly) equal rotations: linear weights are exact to rounding
        safe = np.where(tiny, 1.0, sin)
        w0 = np.where(tiny, 1 - weight, np.sin((1 - weight) * angle) / safe)
        w1 = np.where(tiny, weight, np.sin(weight * angle) / safe)
        quat = w0 * q0 + w1 * q1
        rotvec = quat_to_rotvec(quat / np.linalg.norm(quat, axis=1, keepdims=True))
        return np.concatenate([position, rotvec], -1).reshape(t.shape + (POSE_DIM,))

    def window(self, t: float, n_f: int = N_F, dt: float = DT) -> np.ndarray:
        """The next n_f poses after time t: at t + dt, ..., t + n_f * dt, shape (n_f, 6)."""
        t = float(t)
        tick = round(t / dt)
        if tick * dt != t:  # off the tick grid (a graph's stamps): sampled on its own
            return self.sample(t + dt * np.arange(1, n_f + 1))
        # On the grid of an in-process episode, the windows of the next WINDOW_CHUNK ticks come
        # from one sample() call at the very times (and so with the bits) each window would
        # sample; successive windows share most of their times, each is sampled once.
        key, first, windows = self._windows
        if key != (n_f, dt) or not first <= tick < first + len(windows):
            ticks = tick + np.arange(WINDOW_CHUNK)
            times, where = np.unique((ticks * dt)[:, None] + dt * np.arange(1, n_f + 1), return_inverse=True)
            first, windows = tick, self.sample(times)[where]
            self._windows = ((n_f, dt), first, windows)
        return windows[tick - first].copy()

    def to_csv(self, path: str | Path, dt: float = DT) -> None:
        """Write the trajectory sampled every dt in the format load_csv reads."""
        times = np.arange(0.0, self.duration + 0.5 * dt, dt)
        with open(path, "w", newline="", encoding="utf-8") as stream:
            writer = csv.writer(stream)
            writer.writerow(CSV_COLUMNS)
            for t, pose in zip(times, self.sample(times)):
                writer.writerow([f"{t:.6f}"] + [f"{v:.9g}" for v in pose])


def straight_pose(geometry: pcc.PCCGeometry | None = None) -> np.ndarray:
    """Tip pose (6,) of the straight robot: (0, 0, L) [m], no rotation."""
    g = geometry if geometry is not None else pcc.nominal_geometry()
    return np.array([0.0, 0.0, g.total_length, 0.0, 0.0, 0.0])


def arc_orientation(positions: np.ndarray, total_length: float) -> np.ndarray:
    """Rotation vectors (..., 3) [rad] of the orientation model (module docstring) at positions (..., 3) [m]."""
    positions = np.asarray(positions, float)
    offset = np.hypot(positions[..., 0], positions[..., 1])
    ratio = offset / total_length
    if np.any(ratio >= 0.7):
        raise ValueError("a position is too far from the axis for one arc of the robot's length")
    theta = 2.0 * ratio
    for _ in range(30):  # Newton on h(theta) = (1 - cos theta) / theta = ratio
        safe = np.maximum(theta, 1e-12)
        h = 2.0 * np.sin(0.5 * safe) ** 2 / safe
        dh = np.sin(safe) / safe - h / safe
        theta = np.where(offset > 0, theta - (h - ratio) / dh, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = np.stack([-positions[..., 1], positions[..., 0], np.zeros_like(offset)], -1) / offset[..., None]
    return np.where(offset[..., None] > 0, axis * theta[..., None], 0.0)


# -- paths ------------------------------------------------------------------------------------

def _segment(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / _PATH_STEP)) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _arc(center, radius, start_angle, end_angle):
    n = max(2, int(np.ceil(abs(end_angle - start_angle) * radius / _PATH_STEP)) + 1)
    angles = np.linspace(start_angle, end_angle, n)
    return np.stack([center[0] + radius * np.cos(angles), center[1] + radius * np.sin(angles)], -1)


def _join(pieces):
    """Concatenate pieces of a path, dropping repeated junction points."""
    points = [pieces[0]]
    for piece in pieces[1:]:
        points.append(piece[1:] if np.allclose(piece[0], points[-1][-1]) else piece)
    return np.concatenate(points)


def _letter(name):
    """One continuous pen stroke of a test shape, in letter units (height 1, centred at 0)."""
    w = 0.35  # half width
    if name == "O":
        return _arc((0.0, 0.0), 0.5, 0.0, 2.0 * np.pi)
    if name == "line":
        return _segment((-0.5, 0.0), (0.5, 0.0))
    if name == "T":
        return _join([_segment((0.0, -0.5), (0.0, 0.5)), _segment((0.0, 0.5), (-w, 0.5)),
                      _segment((-w, 0.5), (w, 0.5))])
    if name == "R":  # stem up, top bar, bowl, back to the stem, leg
        return _join([_segment((-w, -0.5), (-w, 0.5)), _segment((-w, 0.5), (0.05, 0.5)),
                      _arc((0.05, 0.25), 0.25, 0.5 * np.pi, -0.5 * np.pi),
                      _segment((0.05, 0.0), (-w, 0.0)), _segment((-w, 0.0), (w, -0.5))])
    if name == "B":  # stem up, upper bowl, middle bar to the stem and back, lower bowl, base bar
        return _join([_segment((-w, -0.5), (-w, 0.5)), _segment((-w, 0.5), (0.0, 0.5)),
                      _arc((0.0, 0.25), 0.25, 0.5 * np.pi, -0.5 * np.pi),
                      _segment((0.0, 0.0), (-w, 0.0)), _segment((-w, 0.0), (0.05, 0.0)),
                      _arc((0.05, -0.25), 0.25, 0.5 * np.pi, -0.5 * np.pi),
                      _segment((0.05, -0.5), (-w, -0.5))])
    raise ValueError(f"unknown shape {name!r}; test shapes are {TEST_SHAPES}")


def _arc_length(points):
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _path_profile(length, speed):
    """Arc length s(t) at constant speed with raised-cosine ramps; returns (s_of_t, duration)."""
    ramp = min(RAMP_TIME, length / speed)
    duration = length / speed + ramp

    def s_of_t(t):
        t = np.clip(t, 0.0, duration)
        up = 0.5 * speed * (t - ramp / np.pi * np.sin(np.pi * t / ramp))
        down_t = duration - t
        down = length - 0.5 * speed * (down_t - ramp / np.pi * np.sin(np.pi * down_t / ramp))
        middle = 0.5 * speed * ramp + speed * (t - ramp)
        return np.where(t < ramp, up, np.where(t > duration - ramp, down, middle))

    return s_of_t, duration


def _minimum_jerk(tau):
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _assemble(name, path_times, path_poses, start_pose, approach_speed):
    """Approach from start_pose (min-jerk line + slerp), settle, then the path (times from 0)."""
    first = path_poses[0]
    distance = np.linalg.norm(first[:3] - start_pose[:3])
    t_approach = max(MIN_APPROACH_TIME, 1.875 * distance / approach_speed)  # peak speed = approach_speed
    n = int(round(t_approach / TABLE_DT))
    tau = _minimum_jerk(np.arange(n) / n)
    rotations = Rotation.from_rotvec(np.stack([start_pose[3:], first[3:]]))
    approach = np.concatenate(
        [start_pose[:3] + tau[:, None] * (first[:3] - start_pose[:3]),
         Slerp([0.0, 1.0], rotations)(tau).as_rotvec()], -1)
    n_settle = int(round(SETTLE_TIME / TABLE_DT))
    tracking_start = (n + n_settle) * TABLE_DT
    times = np.concatenate([np.arange(n + n_settle) * TABLE_DT, tracking_start + path_times])
    poses = np.concatenate([approach, np.repeat(first[None], n_settle, 0), path_poses])
    return Trajectory(times, poses, name=name, tracking_start=tracking_start)


def _task_space_trajectory(name, points, speed, total_length, start_pose):
    """Time-parameterise a 3-D point path by arc length and attach the orientation model."""
    s_points = _arc_length(points)
    v = speed * BASE_SPEED
    s_of_t, duration = _path_profile(s_points[-1], v)
    t = np.arange(0.0, duration, TABLE_DT)
    t = np.append(t, duration) if duration - t[-1] > 1e-9 else t
    s = s_of_t(t)
    position = np.stack([np.interp(s, s_points, points[:, i]) for i in range(3)], -1)
    poses = np.concatenate([position, arc_orientation(position, total_length)], -1)
    return _assemble(name, t, poses, start_pose, BASE_SPEED)


def _check_speed(speed):
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"speed factor must be a positive number, got {speed}")


def make_trajectory(name: str, speed: float = 1.0, seed: int | None = None, height: float = DEFAULT_HEIGHT,
                    center: tuple[float, float] = DEFAULT_CENTER, size: float = DEFAULT_SIZE, duration: float = 60.0,
                    geometry: pcc.PCCGeometry | None = None, start_pose: np.ndarray | None = None) -> Trajectory:
    """Build a reference trajectory.

    name: a test shape ("R", "O", "B", "T", "line"), "structured" (family drawn from the seed),
    a family of STRUCTURED_FAMILIES, or "random". speed: factor on BASE_SPEED. height, center,
    size [m]: plane, centre and size of the test shapes. duration [s]: approximate path duration
    of "random" and the structured families. seed: for the data-collection paths.
    start_pose (6,): where the approach starts (default: the straight pose).
    """
    _check_speed(speed)
    g = geometry if geometry is not None else pcc.nominal_geometry()
    start = straight_pose(g) if start_pose is None else np.asarray(start_pose, float)
    if start.shape != (POSE_DIM,) or not np.all(np.isfinite(start)):
        raise ValueError("start_pose must be 6 finite numbers")
    if name in TEST_SHAPES:
        if not (size > 0 and np.isfinite(height)):
            raise ValueError("size must be positive and height finite")
        letter = _letter(name) * size + np.asarray(center, float)
        points = np.concatenate([letter, np.full((len(letter), 1), float(height))], -1)
        return _task_space_trajectory(name, points, speed, g.total_length, start)
    rng = np.random.default_rng(seed)
    if name == "random":
        return _random_trajectory(rng, speed, duration, g, start)
    if name == "structured":
        name = STRUCTURED_FAMILIES[int(rng.integers(len(STRUCTURED_FAMILIES)))]
    if name in STRUCTURED_FAMILIES:
        points = _structured_path(name, rng, speed * BASE_SPEED * duration, g.total_length)
        return _task_space_trajectory(name, points, speed, g.total_length, start)
    raise ValueError(
        f"unknown trajectory {name!r}; choose one of {TEST_SHAPES + STRUCTURED_FAMILIES + ('structured', 'random')}")


# -- data-collection paths --------------------------------------------------------------------

# Workspace of the data-collection paths: horizontal offsets up to MAX_OFFSET and heights
# between the plane HEIGHT_RANGE[0] and a margin below the height of one arc at that offset.
MAX_OFFSET = 0.10  # [m]
HEIGHT_RANGE = (0.745, 0.766)  # [m]
RANDOM_BENDING = 0.3  # [rad] bound of each section's bending angle on "random" paths


def _arc_height(offset, total_length):
    theta = np.linalg.norm(arc_orientation(np.array([offset, 0.0, 0.0]), total_length))
    return total_length if theta == 0 else total_length * np.sin(theta) / theta


def _structured_path(family, rng, path_length, total_length):
    """A 3-D point path of about path_length [m] of the given family inside the workspace."""
    radius = rng.uniform(0.02, 0.05)
    center_offset = rng.uniform(0.0, MAX_OFFSET - radius)
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    center = center_offset * np.array([np.cos(azimuth), np.sin(azimuth)])
    top = _arc_height(center_offset + radius, total_length) - 0.002
    z = rng.uniform(HEIGHT_RANGE[0], min(top, HEIGHT_RANGE[1]))
    direction = rng.choice([-1.0, 1.0])
    if family == "circle":
        turns = max(1.0, path_length / (2 * np.pi * radius))
        xy = _arc(center, radius, 0.0, direction * 2 * np.pi * turns)
        heights = np.full(len(xy), z)
    elif family == "wave":  # circle whose height oscillates
        turns = max(1.0, path_length / (2 * np.pi * radius))
        xy = _arc(center, radius, 0.0, direction * 2 * np.pi * turns)
        phase = np.linspace(0.0, 2 * np.pi * turns * rng.integers(2, 5), len(xy))
        amplitude = min(0.006, z - HEIGHT_RANGE[0], top - z)
        heights = z + amplitude * np.sin(phase)
    elif family == "lissajous":
        a, b = [(1, 2), (2, 1), (2, 3), (3, 2), (3, 4)][int(rng.integers(5))]
        shift = rng.uniform(0.0, np.pi)
        u = np.linspace(0.0, 2 * np.pi, 4000)
        loop = np.stack([np.sin(a * u + shift), np.sin(b * u)], -1) * radius
        loop_length = _arc_length(loop)[-1]
        repeats = max(1, int(round(path_length / loop_length)))
        xy = center + np.concatenate([loop] + [loop[1:]] * (repeats - 1))
        heights = np.full(len(xy), z)
    elif family == "spiral":  # outwards and back in while the height changes
        turns = rng.uniform(2.0, 4.0)
        angle = np.linspace(0.0, direction * 2 * np.pi * turns, 4000)
        r = radius * (0.2 + 0.8 * np.sin(np.linspace(0.0, np.pi, angle.size)))
        low = HEIGHT_RANGE[0]
        heights = low + (z - low) * (0.5 + 0.5 * np.cos(np.linspace(0.0, 2 * np.pi, angle.size)))
        spiral = np.stack([center[0] + r * np.cos(angle), center[1] + r * np.sin(angle), heights], -1)
        repeats = max(1, int(round(path_length / _arc_length(spiral)[-1])))
        return np.concatenate([spiral] + [spiral[1:]] * (repeats - 1))
    elif family == "star":  # out-and-back strokes: direction reversals excite step responses
        spokes = int(rng.integers(5, 9))
        pieces = []
        for k in range(spokes):
            tip = center + radius * np.array([np.cos(azimuth + 2 * np.pi * k / spokes),
                                              np.sin(azimuth + 2 * np.pi * k / spokes)])
            pieces += [_segment(center, tip), _segment(tip, center)]
        star = _join(pieces)
        repeats = max(1, int(round(path_length / _arc_length(star)[-1])))
        xy = np.concatenate([star] + [star[1:]] * (repeats - 1))
        heights = np.full(len(xy), z)
    elif family == "polygon":
        corners = int(rng.integers(3, 7))
        angles = azimuth + direction * 2 * np.pi * np.arange(corners + 1) / corners
        vertices = center + radius * np.stack([np.cos(angles), np.sin(angles)], -1)
        polygon = _join([_segment(vertices[k], vertices[k + 1]) for k in range(corners)])
        repeats = max(1, int(round(path_length / _arc_length(polygon)[-1])))
        xy = np.concatenate([polygon] + [polygon[1:]] * (repeats - 1))
        heights = np.full(len(xy), z)
    else:
        raise ValueError(f"unknown structured family {family!r}")
    return np.concatenate([xy, heights[:, None]], -1)


def _random_trajectory(rng, speed, duration, geometry, start_pose):
    """Smooth random walk of the bending vectors, cut to duration, retimed to constant tip speed."""
    v = speed * BASE_SPEED
    wanted = v * duration
    knots = [_random_configuration(rng)]
    length = 0.0
    while length < wanted or len(knots) < 3:
        knots.append(_random_configuration(rng))
        tip = pcc.forward_kinematics_configuration(np.array(knots[-2:]), geometry)[0]
        length += np.linalg.norm(tip[1] - tip[0])
    spline = CubicSpline(np.arange(len(knots)), np.array(knots), bc_type="clamped")
    q = spline(np.linspace(0.0, len(knots) - 1, 200 * len(knots)))
    position, rotation = pcc.forward_kinematics_configuration(q, geometry)
    s_points = _arc_length(position)
    keep = int(np.searchsorted(s_points, min(wanted, s_points[-1]))) + 1
    position, rotation, s_points = position[:keep], rotation[:keep], s_points[:keep]
    s_of_t, path_duration = _path_profile(s_points[-1], v)
    t = np.arange(0.0, path_duration, TABLE_DT)
    t = np.append(t, path_duration) if path_duration - t[-1] > 1e-9 else t
    # The configuration path is sampled finely (200 points per knot), so interpolating between
    # its samples (linear in position, slerp in rotation) stays far below a micrometre.
    index = np.interp(s_of_t(t), s_points, np.arange(keep))
    positions = np.stack([np.interp(index, np.arange(keep), position[:, i]) for i in range(3)], -1)
    rotations = Slerp(np.arange(keep), Rotation.from_matrix(rotation))(index).as_rotvec()
    return _assemble("random", t, np.concatenate([positions, rotations], -1), start_pose, BASE_SPEED)


def _random_configuration(rng):
    angle = RANDOM_BENDING * np.sqrt(rng.uniform(0.0, 1.0, pcc.N_SECTIONS))
    direction = rng.uniform(0.0, 2 * np.pi, pcc.N_SECTIONS)
    return np.stack([angle * np.cos(direction), angle * np.sin(direction)], -1).ravel()


# -- CSV ----------------------------------------------------------------------------------------

def load_csv(path: str | Path, approach: bool = True, geometry: pcc.PCCGeometry | None = None,
             start_pose: np.ndarray | None = None, limits: PathLimits | None = None) -> Trajectory:
    """Read a user trajectory: a header row t,x,y,z,rx,ry,rz then one row per pose (SI units:
    s, m, rad; the rotation vector in tdcr_base; a byte-order mark is skipped). Times must lie in
    [0, MAX_DURATION] and increase strictly, and every pose must be one the robot can follow
    (`limits`, default PathLimits(geometry): within reach, not too fast). They are shifted
    so the file's first pose comes at tracking_start. With approach=True (default) the trajectory
    first moves from the straight pose (or start_pose) to the file's first pose and settles.
    Raises ValueError with the file name and line for any malformed content."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"trajectory file {path} does not exist")
    # utf-8-sig: a spreadsheet's CSV starts with a byte-order mark, which is not part of the header.
    try:
        with open(path, newline="", encoding="utf-8-sig") as stream:
            rows = [(line, row) for line, row in enumerate(csv.reader(stream), start=1)
                    if row and any(cell.strip() for cell in row)]
    except UnicodeDecodeError as error:
        raise ValueError(f"{path}: not a UTF-8 text file ({error.reason} at byte {error.start})") from None
    if not rows:
        raise ValueError(f"{path}: empty file; expected a header {','.join(CSV_COLUMNS)}")
    header = [cell.strip().lower() for cell in rows[0][1]]
    if sorted(header) != sorted(CSV_COLUMNS):
        raise ValueError(f"{path}: header must name the columns {','.join(CSV_COLUMNS)} (any order), "
                         f"got {rows[0][1]}")
    order = [header.index(column) for column in CSV_COLUMNS]
    values, lines = [], []
    for line, row in rows[1:]:
        if len(row) != len(CSV_COLUMNS):
            raise ValueError(f"{path}:{line}: expected {len(CSV_COLUMNS)} values, got {len(row)}")
        try:
            numbers = [float(row[i]) for i in order]
        except ValueError:
            raise ValueError(f"{path}:{line}: not a number in {row}") from None
        if not np.all(np.isfinite(numbers)):
            raise ValueError(f"{path}:{line}: non-finite value in {row}")
        if not 0.0 <= numbers[0] <= MAX_DURATION:
            raise ValueError(f"{path}:{line}: time {numbers[0]:g} s is outside [0, {MAX_DURATION:g}] s "
                             "(seconds from the path's start)")
        values.append(numbers)
        lines.append(line)
    if len(values) < 2:
        raise ValueError(f"{path}: needs at least two poses, got {len(values)}")
    data = np.array(values)
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        raise ValueError(f"{path}:{lines[int(np.argmax(steps <= 0)) + 1]}: times must increase strictly")
    violation = (limits if limits is not None else PathLimits(geometry)).violation(data[:, 0], data[:, 1:4])
    if violation is not None:
        raise ValueError(f"{path}:{lines[violation[0]]}: {violation[1]}")
    times = data[:, 0] - data[0, 0]
    poses = data[:, 1:]
    if not approach:
        return Trajectory(times, poses, name=path.stem)
    g = geometry if geometry is not None else pcc.nominal_geometry()
    start = straight_pose(g) if start_pose is None else np.asarray(start_pose, float)
    return _assemble(path.stem, times, poses, start, BASE_SPEED)


# -- what the robot can follow ----------------------------------------------------------------

def max_tip_speed(geometry: pcc.PCCGeometry | None = None, u_max: float = U_MAX) -> float:
    """[m/s] an upper bound of the tip speed the motors can drive: u_max times the sum of the
    column norms of the PCC position Jacobian at the straight pose, where the lever of every
    section is longest (0.89 m/s for the nominal robot; the test shapes run at 23-58 mm/s)."""
    g = geometry if geometry is not None else pcc.nominal_geometry()
    position_jacobian = pcc.jacobian(np.zeros(N_MOTORS), g)[:3]
    return float(u_max * np.linalg.norm(position_jacobian, axis=0).sum())


class PathLimits:
    """The robot's contract for a reference path: every position within `reach` of the base
    (the backbone's length, PCC geometry) and no faster than `speed` between two poses."""

    def __init__(self, geometry=None, u_max=U_MAX):
        g = geometry if geometry is not None else pcc.nominal_geometry()
        self.reach = float(g.total_length)
        self.speed = max_tip_speed(g, u_max)

    def violation(self, times: np.ndarray, positions: np.ndarray) -> tuple[int, str] | None:
        """(index, reason) of the first pose the robot cannot follow, None when all can be; times (n,) [s],
        positions (n, 3) [m]."""
        times, positions = np.asarray(times, float), np.asarray(positions, float)
        distance = np.linalg.norm(positions, axis=1)
        far = np.flatnonzero(distance > self.reach + 1e-6)  # the straight tip is at the reach itself
        if far.size:
            k = int(far[0])
            # In millimetres a tip position reads 1000 times too far: a typical distance / 1000.
            hint = ("; the values look like millimetres: positions are in metres"
                    if 0.25 * self.reach <= distance[k] / 1000.0 <= self.reach else "")
            return k, (f"position {np.round(positions[k], 4).tolist()} is {distance[k]:.3f} m from the base, "
                       f"beyond the robot's reach of {self.reach:.3f} m{hint}")
        step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        speed = step / np.diff(times)
        fast = np.flatnonzero(speed > self.speed)
        if fast.size:
            k = int(fast[0])
            return k + 1, (f"moves {step[k]:.4f} m in {(times[k + 1] - times[k]) * 1e3:.3g} ms "
                           f"({speed[k]:.3g} m/s), faster than the robot's {self.speed:.2f} m/s")
        return None


# -- running a reference on the ticks of the graph ---------------------------------------------

START_MODES = ("controller", "immediately")
CONTROLLER_RUNNING = 1  # tdcr_msgs/ControllerStatus.STATE_RUNNING
CONTROLLER_HOLD = 2  # tdcr_msgs/ControllerStatus.STATE_HOLD


class ReferenceSchedule:
    """When a reference trajectory runs, on the clock of the driver's ticks (no ROS).

    build(start_pose) returns the Trajectory to run, approaching from start_pose (6,) or, for
    None, from the straight pose. The trajectory starts at a tick: with start_on="controller"
    at the first tick after a controller reports RUNNING for the first time since it was idle
    or faulted (an enable; one that resumes from HOLD continues the running trajectory), with "immediately"
    at the first tick; request_start() (re)starts it at the next tick. It approaches from the
    newest measured tip pose when there is one. Before it starts, the window holds that pose
    (or the trajectory's start), so an enabled controller stays where it is.
    """

    def __init__(self, build, start_on="controller", reach=None):
        if start_on not in START_MODES:
            raise ValueError(f"start_on must be one of {START_MODES}, got {start_on!r}")
        self._build = build
        self.start_on = start_on
        self.trajectory = None
        self.start_stamp = None
        self._start_pending = start_on == "immediately"
        self._tip = None
        self._armed = start_on == "controller"  # the next RUNNING status starts the trajectory
        self._idle_pose = build(None).sample(0.0)
        # A tip pose farther from the base than the robot is long is a measurement error, not a
        # place to plan an approach from.
        self.reach = float(reach) if reach is not None else pcc.nominal_geometry().total_length

    def request_start(self) -> None:
        """(Re)start the trajectory at the next tick."""
        self._start_pending = True

    def on_controller_state(self, state: int) -> None:
        """A ControllerStatus state: the first RUNNING after idle or fault starts the trajectory at the next tick."""
        if state == CONTROLLER_RUNNING and self._armed:
            self._start_pending = True
            self._armed = False
        elif state not in (CONTROLLER_RUNNING, CONTROLLER_HOLD):  # idle or fault: the next run is a new start
            self._armed = True

    def on_tip_pose(self, pose: np.ndarray) -> None:
        """The newest measured tip pose (6,) [p (m), rotvec (rad)]; a non-finite or out-of-reach one is ignored."""
        pose = np.asarray(pose, float)
        if pose.shape == (POSE_DIM,) and np.all(np.isfinite(pose)) and np.linalg.norm(pose[:3]) <= self.reach:
            self._tip = pose

    def window(self, stamp: float, n_f: int = N_F, dt: float = DT) -> np.ndarray:
        """The window (n_f, 6) to publish with the tick `stamp` [s]: poses at stamp + dt ... + n_f dt."""
        if self._start_pending:
            self.trajectory = self._build(self._tip)
            self.start_stamp = float(stamp)
            self._start_pending = False
        if self.trajectory is None:
            hold = self._tip if self._tip is not None else self._idle_pose
            return np.repeat(hold[None], n_f, axis=0)
        return self.trajectory.window(float(stamp) - self.start_stamp, n_f=n_f, dt=dt)

    def finished(self, stamp: float) -> bool:
        """True once the running trajectory has reached its final pose."""
        return self.trajectory is not None and float(stamp) - self.start_stamp >= self.trajectory.duration
