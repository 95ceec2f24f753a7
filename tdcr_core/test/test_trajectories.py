"""Reference trajectories: shapes, speeds, windows, data-collection paths and the CSV loader."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tdcr_core import pcc, trajectories
from tdcr_core.observation import DT, N_F
from tdcr_core.trajectories import (
    BASE_SPEED,
    DEFAULT_HEIGHT,
    DEFAULT_SIZE,
    STRUCTURED_FAMILIES,
    TEST_SHAPES,
    Trajectory,
    arc_orientation,
    load_csv,
    make_trajectory,
    straight_pose,
)


def _path(trajectory, dt=DT):
    times = np.arange(trajectory.tracking_start, trajectory.duration, dt)
    return times, trajectory.sample(times)


def _speeds(poses, dt=DT):
    return np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1) / dt


@pytest.mark.parametrize("shape", TEST_SHAPES)
def test_shapes_start_straight_and_lie_in_the_plane(shape):
    trajectory = make_trajectory(shape)
    np.testing.assert_allclose(trajectory.sample(0.0), straight_pose(), atol=1e-12)
    _, poses = _path(trajectory)
    np.testing.assert_allclose(poses[:, 2], DEFAULT_HEIGHT, atol=1e-12)
    extent = poses[:, :2].max(0) - poses[:, :2].min(0)
    assert DEFAULT_SIZE * 0.65 <= extent.max() <= DEFAULT_SIZE * 1.0001
    # The approach is smooth: no jump in position between consecutive samples.
    all_poses = trajectory.sample(np.arange(0.0, trajectory.duration, DT))
    assert _speeds(all_poses).max() <= BASE_SPEED * 1.01


@pytest.mark.parametrize("speed", [1.0, 1.7, 2.5])
def test_speed_factor_sets_the_path_speed(speed):
    trajectory = make_trajectory("O", speed=speed)
    _, poses = _path(trajectory)
    v = _speeds(poses)
    cruise = v[len(v) // 4: 3 * len(v) // 4]
    np.testing.assert_allclose(cruise, speed * BASE_SPEED, rtol=2e-3)
    circumference = np.pi * DEFAULT_SIZE
    path_time = trajectory.duration - trajectory.tracking_start
    assert path_time == pytest.approx(circumference / (speed * BASE_SPEED) + 0.5, rel=1e-3)


def test_circle_closes_in_position_and_orientation():
    trajectory = make_trajectory("O")
    start, end = trajectory.sample([trajectory.tracking_start, trajectory.duration])
    np.testing.assert_allclose(start, end, atol=1e-9)


def test_orientation_model_is_a_single_arc_over_the_offset():
    length = 0.768
    for offset in (0.0, 0.01, 0.08):
        for azimuth in (0.0, 1.0, -2.5):
            p = np.array([offset * np.cos(azimuth), offset * np.sin(azimuth), 0.7])
            rotvec = arc_orientation(p, length)
            theta = np.linalg.norm(rotvec)
            if offset == 0.0:
                assert theta == 0.0
                continue
            assert length * (1 - np.cos(theta)) / theta == pytest.approx(offset, rel=1e-10)
            # The tip's z axis leans towards the offset direction.
            lean = Rotation.from_rotvec(rotvec).apply([0.0, 0.0, 1.0])
            np.testing.assert_allclose(np.arctan2(lean[1], lean[0]), azimuth, atol=1e-9)
    with pytest.raises(ValueError, match="too far"):
        arc_orientation(np.array([0.6, 0.0, 0.5]), length)


def test_shape_orientations_are_reachable_by_the_pcc_model():
    # Each reference pose of the test plane has a PCC configuration (position and tilt).
    g = pcc.nominal_geometry()
    trajectory = make_trajectory("R")
    _, poses = _path(trajectory, dt=1.0)
    q = np.full(6, 1e-3)
    for pose in poses:
        target = Rotation.from_rotvec(pose[3:])
        weights = np.array([1, 1, 1, 0.05, 0.05, 0.05])
        for _ in range(100):  # Levenberg-Marquardt on the pose with the angular-velocity Jacobian
            p, rot = pcc.forward_kinematics_configuration(q, g)
            error = weights * np.concatenate([pose[:3] - p, (target * Rotation.from_matrix(rot).inv()).as_rotvec()])
            jac = weights[:, None] * pcc.configuration_jacobian(q, g)
            q = q + np.linalg.solve(jac.T @ jac + 1e-6 * np.eye(6), jac.T @ error)
        p, rot = pcc.forward_kinematics_configuration(q, g)
        assert np.linalg.norm(p - pose[:3]) < 1e-6
        # Twist about the tip axis is the PCC chain's weakest direction: allow 0.06 deg there.
        assert (target * Rotation.from_matrix(rot).inv()).magnitude() < 1e-3
        assert np.max(np.hypot(q[0::2], q[1::2])) < 0.8  # moderate bending


def test_window_is_the_next_poses_and_holds_the_end():
    trajectory = make_trajectory("line")
    t = 3.21
    window = trajectory.window(t)
    assert window.shape == (N_F, 6)
    np.testing.assert_allclose(window, trajectory.sample(t + DT * np.arange(1, N_F + 1)))
    late = trajectory.window(trajectory.duration + 5.0, n_f=7)
    np.testing.assert_allclose(late, np.repeat(trajectory.sample(trajectory.duration)[None], 7, 0))
    assert trajectory.window(0.0, n_f=3, dt=0.1).shape == (3, 6)


def test_windows_on_the_tick_grid_have_the_bits_of_their_own_sample():
    # Windows of an in-process episode come in chunks; each must equal sample() at its times.
    trajectory = make_trajectory("random", speed=2.5, seed=3, duration=8.0)
    ticks = list(range(int(trajectory.duration / DT) + 60)) + [7, 3, 600]  # past the end, then backwards
    for k in ticks:
        expected = trajectory.sample(k * DT + DT * np.arange(1, N_F + 1))
        np.testing.assert_array_equal(trajectory.window(k * DT), expected)
    window = trajectory.window(20 * DT, n_f=3)
    window[:] = 0.0  # a copy: the next window is not changed by its caller
    np.testing.assert_array_equal(trajectory.window(20 * DT, n_f=3), trajectory.sample(20 * DT + DT * np.arange(1, 4)))
    off_grid = 1.2345
    np.testing.assert_array_equal(trajectory.window(off_grid), trajectory.sample(off_grid + DT * np.arange(1, N_F + 1)))


def test_sample_shapes():
    trajectory = make_trajectory("T")
    assert trajectory.sample(1.0).shape == (6,)
    assert trajectory.sample([1.0, 2.0]).shape == (2, 6)
    assert trajectory.sample(np.zeros((2, 3))).shape == (2, 3, 6)


@pytest.mark.parametrize("family", STRUCTURED_FAMILIES + ("random",))
def test_data_paths_are_seeded_smooth_and_inside_the_workspace(family):
    a = make_trajectory(family, seed=4, duration=20.0)
    b = make_trajectory(family, seed=4, duration=20.0)
    c = make_trajectory(family, seed=5, duration=20.0)
    times = np.arange(0.0, a.duration, DT)
    np.testing.assert_array_equal(a.sample(times), b.sample(times))
    assert not np.allclose(a.sample(a.tracking_start + 1.0), c.sample(c.tracking_start + 1.0))
    poses = a.sample(times)
    assert _speeds(poses).max() <= BASE_SPEED * 1.01
    assert 10.0 <= a.duration - a.tracking_start <= 40.0
    assert np.all(poses[:, 2] > 0.70) and np.all(np.hypot(poses[:, 0], poses[:, 1]) < 0.2)


def test_structured_draws_a_family_from_the_seed():
    names = {make_trajectory("structured", seed=s, duration=5.0).name for s in range(12)}
    assert names <= set(STRUCTURED_FAMILIES) and len(names) >= 3


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown trajectory"):
        make_trajectory("S")
    with pytest.raises(ValueError, match="speed"):
        make_trajectory("O", speed=0.0)
    with pytest.raises(ValueError, match="start_pose"):
        make_trajectory("O", start_pose=[0, 0, 1])
    with pytest.raises(ValueError, match="strictly increasing"):
        Trajectory([0.0, 1.0, 1.0], np.zeros((3, 6)))
    with pytest.raises(ValueError, match="shape"):
        Trajectory([0.0, 1.0], np.zeros((2, 7)))


def test_csv_round_trip_with_and_without_approach(tmp_path):
    original = make_trajectory("B", speed=2.5)
    path = tmp_path / "letter_b.csv"
    original.to_csv(path, dt=0.01)  # the stored spacing: the file reproduces the trajectory
    exact = load_csv(path, approach=False)
    assert exact.name == "letter_b"
    times = np.arange(0.0, original.duration, 0.037)
    np.testing.assert_allclose(exact.sample(times), original.sample(times), atol=2e-6)
    approached = load_csv(path)
    # The file starts at the straight pose, so the approach is the minimum: settle, then the file.
    np.testing.assert_allclose(approached.sample(0.0), straight_pose(), atol=1e-9)
    np.testing.assert_allclose(approached.sample(approached.tracking_start + times),
                               exact.sample(times), atol=1e-9)


def _write(tmp_path, text):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("", "empty file"),
    ("t,x,y,z\n0,0,0,0.7\n", "header must name"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,0.7,0,0,0\n", "at least two poses"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,0.7,0,0,0\n1,0,0,0.7,0,0\n", "bad.csv:3: expected 7 values"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,0.7,0,0,0\n1,0,zero,0.7,0,0,0\n", "bad.csv:3: not a number"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,0.7,0,0,0\n1,0,nan,0.7,0,0,0\n", "bad.csv:3: non-finite"),
    ("t,x,y,z,rx,ry,rz\n0,0,0,0.7,0,0,0\n1,0,0,0.7,0,0,0\n1,0,0,0.7,0,0,0\n", "bad.csv:4: times must increase"),
])
def test_csv_errors(tmp_path, text, message):
    with pytest.raises(ValueError, match=message):
        load_csv(_write(tmp_path, text))


_HEADER = "t,x,y,z,rx,ry,rz\n"


@pytest.mark.parametrize("rows, message", [
    # 2 m away at z = -3 m: beyond the reach, no millimetre hint
    ("0,0,0,0.7,0,0,0\n10,2.0,0,-3.0,0,0,0\n", r"bad.csv:3: position \[2.0, 0.0, -3.0\] is 3.606 m from the base, "
                                              r"beyond the robot's reach of 0.768 m$"),
    # positions in millimetres
    ("0,50,0,760,0,0,0\n1,60,0,760,0,0,0\n", "bad.csv:2: .* beyond the robot's reach .*look like millimetres"),
    # a jump of 0.2 m in 1 ms
    ("0,0,0,0.7,0,0,0\n1,0,0,0.7,0,0,0\n1.001,0.2,0,0.7,0,0,0\n",
     r"bad.csv:4: moves 0.2000 m in 1 ms \(200 m/s\), faster than the robot's 0.89 m/s"),
    ("0,0,0,0.7,0,0,0\n1e12,0,0,0.7,0,0,0\n", r"bad.csv:3: time 1e\+12 s is outside \[0, 3600\] s"),
    ("-1,0,0,0.7,0,0,0\n1,0,0,0.7,0,0,0\n", r"bad.csv:2: time -1 s is outside"),
])
def test_csv_the_robot_cannot_follow_is_refused_with_its_line(tmp_path, rows, message):
    with pytest.raises(ValueError, match=message):
        load_csv(_write(tmp_path, _HEADER + rows))


def test_csv_line_numbers_count_blank_lines(tmp_path):
    with pytest.raises(ValueError, match="bad.csv:5: moves"):
        load_csv(_write(tmp_path, _HEADER + "0,0,0,0.7,0,0,0\n\n\n0.1,0.5,0,0.5,0,0,0\n"))


def test_csv_from_a_spreadsheet_with_a_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbf" + (_HEADER + "0,0.01,0,0.7,0,0,0\r\n1,0.02,0,0.7,0,0,0\r\n").encode())
    assert load_csv(path, approach=False).duration == pytest.approx(1.0)
    path.write_bytes(b"t,x\n\xff\xfe")
    with pytest.raises(ValueError, match="excel.csv: not a UTF-8 text file"):
        load_csv(path)


def test_path_limits_come_from_the_robot():
    limits = trajectories.PathLimits()
    assert limits.reach == pytest.approx(pcc.nominal_geometry().total_length)
    # the fastest shipped reference (2.5x) is far below the bound, which halves with u_max
    assert 2.5 * trajectories.BASE_SPEED < limits.speed / 10
    assert trajectories.max_tip_speed(u_max=0.5 * trajectories.U_MAX) == pytest.approx(0.5 * limits.speed)
    straight = make_trajectory("O")
    times = np.arange(0.0, straight.duration, DT)
    assert limits.violation(times, straight.sample(times)[:, :3]) is None


def test_csv_missing_file_and_column_order(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_csv(tmp_path / "none.csv")
    path = _write(tmp_path, "rz,ry,rx,z,y,x,t\n0,0,0.1,0.7,0,0.01,5\n0,0,0.1,0.7,0,0.02,6\n")
    trajectory = load_csv(path, approach=False)
    np.testing.assert_allclose(trajectory.sample(0.5), [0.015, 0.0, 0.7, 0.1, 0.0, 0.0])
    assert trajectory.duration == pytest.approx(1.0)


def _schedule(start_on="controller"):
    built = []

    def build(start_pose):
        built.append(start_pose)
        return make_trajectory("line", start_pose=start_pose)

    return trajectories.ReferenceSchedule(build, start_on), built


def test_schedule_holds_until_a_controller_is_enabled_then_starts_from_the_tip():
    schedule, built = _schedule()
    np.testing.assert_allclose(schedule.window(10.0, n_f=3), np.repeat(straight_pose()[None], 3, 0))
    tip = np.array([0.01, 0.0, 0.767, 0.0, 0.02, 0.0])
    schedule.on_tip_pose(tip)
    np.testing.assert_allclose(schedule.window(10.02, n_f=3), np.repeat(tip[None], 3, 0))
    schedule.on_controller_state(0)  # idle
    assert schedule.trajectory is None
    schedule.on_controller_state(trajectories.CONTROLLER_RUNNING)
    window = schedule.window(10.04, n_f=3)
    assert schedule.start_stamp == pytest.approx(10.04)
    np.testing.assert_allclose(built[-1], tip)
    np.testing.assert_allclose(window, schedule.trajectory.window(0.0, n_f=3))
    np.testing.assert_allclose(schedule.window(12.04, n_f=3), schedule.trajectory.window(2.0, n_f=3))
    # A hold and back does not restart; an enable after a fault does, even through a hold.
    schedule.on_controller_state(trajectories.CONTROLLER_HOLD)
    schedule.on_controller_state(trajectories.CONTROLLER_RUNNING)
    schedule.window(12.06)
    assert schedule.start_stamp == pytest.approx(10.04)
    schedule.on_controller_state(3)  # fault
    schedule.on_controller_state(trajectories.CONTROLLER_HOLD)
    schedule.on_controller_state(trajectories.CONTROLLER_RUNNING)
    schedule.window(13.0)
    assert schedule.start_stamp == pytest.approx(13.0)
    assert not schedule.finished(13.5) and schedule.finished(13.0 + schedule.trajectory.duration)


def test_schedule_immediately_and_restart():
    schedule, _ = _schedule("immediately")
    schedule.window(5.0)
    assert schedule.start_stamp == pytest.approx(5.0)
    schedule.on_tip_pose(np.full(6, np.nan))  # ignored
    schedule.request_start()
    schedule.window(7.0)
    assert schedule.start_stamp == pytest.approx(7.0)
    with pytest.raises(ValueError, match="start_on"):
        trajectories.ReferenceSchedule(lambda pose: make_trajectory("O"), "later")


def test_schedule_ignores_tip_poses_the_robot_cannot_reach():
    schedule, _ = _schedule("immediately")
    schedule.on_tip_pose(np.array([1e6, 0.0, 1e6, 0.0, 0.0, 0.0]))
    window = schedule.window(0.0)
    assert np.all(np.isfinite(window)) and np.all(np.linalg.norm(window[:, :3], axis=1) <= schedule.reach)
