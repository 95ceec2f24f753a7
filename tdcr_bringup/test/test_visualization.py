"""The visualizer's logic: PCC backbone from motor lengths, the plant/PCC choice, traces, the animation."""

import numpy as np

from tdcr_bringup.visualization import Trace, VisualizerState, pcc_backbone, write_animation
from tdcr_core import pcc


def test_pcc_backbone_runs_from_the_base_to_the_pcc_tip():
    straight = pcc_backbone(np.zeros(9))
    assert np.allclose(straight[0], 0.0) and np.allclose(straight[:, :2], 0.0)
    assert np.isclose(straight[-1, 2], pcc.nominal_geometry().total_length)
    lengths = pcc.lengths_from_configuration(np.array([0.3, 0.1, -0.2, 0.4, 0.5, 0.0]))
    bent = pcc_backbone(lengths, points_per_section=6)
    assert bent.shape == (19, 3)
    assert np.allclose(bent[-1], pcc.forward_kinematics(lengths)[0], atol=1e-9)
    # arcs have constant length per section: equal steps along each section
    steps = np.linalg.norm(np.diff(bent, axis=0), axis=1)
    assert np.allclose(steps[:6], steps[0], rtol=1e-3) and abs(bent[-1, 0]) > 0.05


def test_state_draws_the_plant_chain_while_fresh_and_pcc_otherwise():
    state = VisualizerState(trace_points=3, backbone_timeout=0.5)
    assert state.backbone(0.0) == (None, None)
    state.on_motor_state(np.zeros(9))
    points, source = state.backbone(0.0)
    assert source == "pcc" and np.isclose(points[-1, 2], pcc.nominal_geometry().total_length)
    chain = np.array([[0, 0, 0], [0.01, 0, 0.3], [0.05, 0, 0.7]])
    state.on_backbone(10.0, chain)
    assert state.backbone(10.4)[1] == "plant" and np.array_equal(state.backbone(10.4)[0], chain)
    assert state.backbone(10.6)[1] == "pcc", "a driver that stopped sending is not drawn as if it were live"
    for k in range(5):
        state.on_tip([k, 0.0, 0.7])
    state.on_tip([np.nan, 0, 0])
    assert np.array_equal(state.tip_trace.points()[:, 0], [2, 3, 4])


def test_trace_spacing_and_the_animation(tmp_path):
    trace = Trace(max_points=10, min_spacing=0.01)
    assert trace.add([0, 0, 0]) and not trace.add([0.005, 0, 0]) and trace.add([0.02, 0, 0])
    times = np.arange(3) * 0.5
    backbones = [pcc_backbone(pcc.lengths_from_configuration(np.array([0.1 * k, 0, 0, 0, 0, 0]))) for k in range(3)]
    tips = (times, np.array([b[-1] for b in backbones]))
    gif = write_animation(times, backbones, tips[1], tips, tmp_path / "robot.gif", still=tmp_path / "last.png")
    assert gif.read_bytes()[:3] == b"GIF" and (tmp_path / "last.png").stat().st_size > 5_000


def test_shipped_rviz_and_foxglove_configs_show_the_visualizer_topics():
    import json
    import re

    import yaml

    from tdcr_core.resources import config_path
    from tdcr_core.topics import NAMESPACE, VISUALIZATION_BACKBONE, VISUALIZATION_PATHS

    published = {f"{NAMESPACE}/{t}" for t in [VISUALIZATION_BACKBONE, *VISUALIZATION_PATHS.values()]}
    rviz = yaml.safe_load(config_path("tdcr_bringup", "tdcr.rviz").read_text())
    rviz_topics = {d["Topic"]["Value"] for d in rviz["Visualization Manager"]["Displays"] if "Topic" in d}
    assert rviz_topics == published and rviz["Visualization Manager"]["Global Options"]["Fixed Frame"] == "tdcr_base"
    layout = config_path("tdcr_bringup", "foxglove_layout.json").read_text()
    json.loads(layout)
    assert set(re.findall(rf'"({NAMESPACE}/visualization/\w+)"', layout)) == published


def _fresh_path(points, stamp):
    """The Path the visualizer publishes for points (n, 3), built from scratch."""
    from geometry_msgs.msg import Point, PoseStamped
    from nav_msgs.msg import Path

    from tdcr_core.observation import BASE_FRAME

    path = Path()
    path.header.stamp, path.header.frame_id = stamp, BASE_FRAME
    for x, y, z in np.asarray(points, float).reshape(-1, 3).tolist():
        pose = PoseStamped(header=path.header)
        pose.pose.position = Point(x=x, y=y, z=z)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


def test_path_messages_equal_fresh_ones_while_their_poses_are_kept():
    from builtin_interfaces.msg import Time

    from tdcr_bringup.visualizer_node import PathMessage, TracePath

    rng = np.random.default_rng(0)
    trace = Trace(max_points=7)
    path = TracePath(trace)
    window = PathMessage()
    for publish in range(12):
        for _ in range(rng.integers(0, 5)):
            trace.add(rng.normal(size=3))
        if publish == 8:
            trace.clear()
            trace.add(rng.normal(size=3))
        stamp = Time(sec=publish, nanosec=7)
        assert path.update(stamp) == _fresh_path(trace.points(), stamp)
        points = rng.normal(size=(int(rng.integers(0, 6)), 3))
        assert window.show(points, stamp) == _fresh_path(points, stamp)
    kept = {id(pose) for pose in path.update(Time(sec=20)).poses}
    trace.add([9.0, 9.0, 9.0])
    assert len(kept & {id(pose) for pose in path.update(Time(sec=21)).poses}) == len(kept) - (len(kept) == 7)
