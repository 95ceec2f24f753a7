"""The shared tick and safety logic of the controller nodes, driven with the real Jacobian core."""

import re

import numpy as np
import pytest

from tdcr_controller.controller_loop import (
    STALE_FROM_BRIDGE,
    STATE_FAULT,
    STATE_HOLD,
    STATE_IDLE,
    STATE_RUNNING,
    ControllerLoop,
    LoopConfig,
    Workspace,
)
from tdcr_controller.jacobian import JacobianController
from tdcr_core.observation import DT, rotation_error
from tdcr_core.trajectories import make_trajectory

TRAJECTORY = make_trajectory("O", speed=1.0)
TIP = np.array([0.01, 0.0, 0.765])
ROT = np.array([0.0, 0.02, 0.0])
LENGTHS = np.array([1e-3, -5e-4, -5e-4, 0, 0, 0, 0, 0, 0])


class Graph:
    """Feeds a loop the messages of one tick the way the graph delivers them."""

    def __init__(self, loop):
        self.loop = loop
        self.k = 0
        self.now = 0.0

    def tick(self, pose=True, pose_delay=0.005, reference=True, tip=TIP):
        stamp = 1000.0 + 0.02 * self.k
        self.now = 0.02 * self.k
        outputs = []
        if reference:
            self.loop.on_reference(stamp, TRAJECTORY.window(8.4 + 0.02 * self.k))
        outputs += self.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), self.now)
        outputs += self.loop.check(self.now + pose_delay / 2)
        if pose:
            outputs += self.loop.on_tip_pose(stamp, tip, ROT, self.now + pose_delay)
        self.k += 1
        return outputs


def make_loop(**config):
    return ControllerLoop(JacobianController("hybrid"), LoopConfig(**config))


def test_zero_until_enabled_then_one_command_per_tick():
    graph = Graph(make_loop())
    for _ in range(3):
        (out,) = graph.tick()
        assert out.state == STATE_IDLE and not out.active
        np.testing.assert_array_equal(out.command, np.zeros(9))
    graph.loop.enable()
    for _ in range(5):
        (out,) = graph.tick()
        assert out.state == STATE_RUNNING and out.active and out.reason == ""
        assert np.abs(out.command).max() > 0
        assert out.stamp == 1000.0 + 0.02 * (graph.k - 1)
    target = TRAJECTORY.window(8.4 + 0.02 * (graph.k - 2))[0]  # r[0] of the tick before: where the tip was sent
    assert out.position_error == pytest.approx(np.linalg.norm(TIP - target[:3]), abs=1e-12)
    assert out.rotation_error == pytest.approx(float(rotation_error(ROT, target[3:])[0]), abs=1e-12)
    graph.loop.disable()
    (out,) = graph.tick()
    assert out.state == STATE_IDLE and not np.any(out.command)


def test_a_pose_that_arrives_after_the_next_tick_still_answers_its_tick():
    loop = make_loop()
    loop.enable()
    window = TRAJECTORY.window(8.4)
    loop.on_reference(1.00, window)
    assert loop.on_motor_state(1.00, LENGTHS, np.zeros(9), 0.0) == []
    loop.on_reference(1.02, window)
    assert loop.on_motor_state(1.02, LENGTHS, np.zeros(9), 0.02) == []
    (first,) = loop.on_tip_pose(1.00, TIP, ROT, 0.03)
    (second,) = loop.on_tip_pose(1.02, TIP, ROT, 0.045)
    assert (first.stamp, second.stamp) == (1.00, 1.02)
    assert first.active and second.active


def test_stale_tip_pose_gives_zero_and_hold_then_recovers():
    graph = Graph(make_loop(pose_timeout=0.03))
    graph.loop.enable()
    graph.tick()
    assert graph.tick(pose=False) == []
    outputs = graph.loop.check(graph.now + 0.05)
    (held,) = outputs
    assert held.state == STATE_HOLD and "tip_pose stale" in held.reason
    np.testing.assert_array_equal(held.command, np.zeros(9))
    (back,) = graph.tick()
    assert back.state == STATE_RUNNING and back.active


def test_a_tick_the_bridge_has_no_pose_for_is_answered_with_zero_at_once():
    graph = Graph(make_loop(pose_timeout=0.05))
    graph.loop.enable()
    graph.tick()
    assert graph.tick(pose=False) == []
    stamp = 1000.0 + 0.02 * (graph.k - 1)
    (held,) = graph.loop.on_stale_tip_pose(stamp, graph.now + 0.004)  # long before pose_timeout
    assert held.stamp == stamp and held.state == STATE_HOLD and held.reason == STALE_FROM_BRIDGE
    np.testing.assert_array_equal(held.command, np.zeros(9))
    assert graph.loop.check(graph.now + 0.1) == []  # answered once: the timeout finds nothing left
    (back,) = graph.tick()
    assert back.state == STATE_RUNNING and back.active


def test_a_stale_notice_that_comes_before_its_tick_answers_the_tick_when_it_comes():
    loop = make_loop()
    loop.enable()
    loop.on_reference(1.00, TRAJECTORY.window(8.4))
    assert loop.on_stale_tip_pose(1.00, 0.0) == []
    (held,) = loop.on_motor_state(1.00, LENGTHS, np.zeros(9), 0.001)
    assert held.stamp == 1.00 and held.reason == STALE_FROM_BRIDGE and not np.any(held.command)


def test_a_later_pose_answers_older_ticks_with_zero():
    graph = Graph(make_loop())
    graph.loop.enable()
    graph.tick(pose=False)
    outputs = graph.tick()
    assert [o.state for o in outputs] == [STATE_HOLD, STATE_RUNNING]
    assert not np.any(outputs[0].command) and np.any(outputs[1].command)


def test_a_tick_that_comes_again_after_its_answer_is_not_answered_twice():
    graph = Graph(make_loop(pose_timeout=0.03))
    graph.loop.enable()
    graph.tick()
    (answered,) = graph.tick()
    earlier = answered.stamp - 0.02
    for stamp in (answered.stamp, earlier):  # the same tick again, then an older one
        assert graph.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), graph.now + 0.01) == []
        assert graph.loop.on_tip_pose(stamp, TIP, ROT, graph.now + 0.01) == []
    assert graph.loop.check(graph.now + 0.06) == []
    (next_tick,) = graph.tick()
    assert next_tick.stamp > answered.stamp and next_tick.active


def test_stale_motor_state_gives_zero_and_hold():
    graph = Graph(make_loop(input_timeout=0.1))
    graph.loop.enable()
    graph.tick()
    (out,) = graph.loop.check(graph.now + 0.25)
    assert out.state == STATE_HOLD and out.stamp is None and "motor_state stale" in out.reason
    assert not np.any(out.command)
    fresh = make_loop()
    fresh.enable()
    (out,) = fresh.check(0.0)
    assert out.state == STATE_HOLD and "never received" in out.reason


def test_missing_reference_holds():
    graph = Graph(make_loop(reference_timeout=0.05))
    graph.loop.enable()
    (out,) = graph.tick(reference=False)
    assert out.state == STATE_HOLD and "reference stale" in out.reason and not np.any(out.command)


@pytest.mark.parametrize("workspace, outside", [
    (Workspace("cylinder", center=(0.0, 0.0), radius=0.05, z_min=0.5, z_max=0.8), [0.06, 0.0, 0.7]),
    (Workspace("cylinder", center=(0.0, 0.0), radius=0.05, z_min=0.5, z_max=0.8), [0.0, 0.0, 0.81]),
    (Workspace("box", box_min=(-0.1, -0.1, 0.6), box_max=(0.1, 0.1, 0.8)), [0.0, -0.11, 0.7]),
])
def test_tip_outside_the_workspace_faults_until_enabled_again(workspace, outside):
    graph = Graph(make_loop(workspace=workspace))
    graph.loop.enable()
    (out,) = graph.tick()
    assert out.state == STATE_RUNNING
    (out,) = graph.tick(tip=np.array(outside))
    assert out.state == STATE_FAULT and "outside the workspace" in out.reason and not np.any(out.command)
    (out,) = graph.tick()  # back inside: still a fault, still zero
    assert out.state == STATE_FAULT and not np.any(out.command)
    graph.loop.enable()
    (out,) = graph.tick()
    assert out.state == STATE_RUNNING and np.any(out.command)


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="workspace shape"):
        Workspace("sphere")
    with pytest.raises(ValueError, match="box_min < box_max"):
        Workspace("box", box_min=(0, 0, 0), box_max=(0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="pose_timeout must be positive"):
        LoopConfig(pose_timeout=0.0)


def _running_graph():
    graph = Graph(make_loop())
    graph.loop.enable()
    (out,) = graph.tick()
    assert out.state == STATE_RUNNING and out.active
    return graph


def test_a_refused_tip_pose_holds_its_tick_with_the_reason_then_recovers():
    graph = _running_graph()
    stamp = 1000.0 + 0.02 * graph.k
    graph.loop.on_reference(stamp, TRAJECTORY.window(8.4))
    assert graph.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), 0.0) == []
    (out,) = graph.loop.on_refused_tip_pose(stamp, "frame 'mocap', expected 'tdcr_base'", 0.005)
    graph.k += 1
    assert out.stamp == stamp and out.state == STATE_HOLD and not out.active
    assert out.reason == "tip_pose refused: frame 'mocap', expected 'tdcr_base'"
    np.testing.assert_array_equal(out.command, np.zeros(9))
    (out,) = graph.tick()  # a pose in tdcr_base again: a hold, not a fault
    assert out.state == STATE_RUNNING and out.active


def test_a_second_live_reference_publisher_holds_until_one_is_left():
    graph = _running_graph()
    graph.loop.set_reference_publishers(2, ["/tdcr/reference", "/tdcr/rogue"])
    for _ in range(3):
        (out,) = graph.tick()
        assert out.state == STATE_HOLD and not out.active
        assert out.reason == ("reference has 2 live publishers (/tdcr/reference, /tdcr/rogue): "
                              "which one to follow is unknown")
    graph.loop.set_reference_publishers(1)
    (out,) = graph.tick()
    assert out.state == STATE_RUNNING and out.active


@pytest.mark.parametrize("offset, message", [
    (np.array([10.0, 0.0, 0.0]), r"reference refused: poses\[0\] position .* beyond the robot's reach of 0.768 m"),
    (np.array([0.0, 0.0, 759.0]), r"reference refused: poses\[0\] .*look like millimetres"),
])
def test_a_reference_window_out_of_reach_holds_with_the_reason(offset, message):
    graph = _running_graph()
    stamp = 1000.0 + 0.02 * graph.k
    graph.loop.on_reference(stamp, TRAJECTORY.window(8.4) + np.concatenate([offset, np.zeros(3)]))
    graph.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), 0.0)
    (out,) = graph.loop.on_tip_pose(stamp, TIP, ROT, 0.005)
    assert out.state == STATE_HOLD and not out.active
    assert pytest.approx(0.0) == np.abs(out.command).max()
    assert re.search(message, out.reason), out.reason


def test_a_reference_window_jumping_faster_than_the_robot_holds():
    graph = _running_graph()
    stamp = 1000.0 + 0.02 * graph.k
    window = TRAJECTORY.window(8.4)
    window[10:, 2] -= 0.2  # down 0.2 m within one 20 ms step: 10 m/s
    graph.loop.on_reference(stamp, window)
    graph.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), 0.0)
    (out,) = graph.loop.on_tip_pose(stamp, TIP, ROT, 0.005)
    assert out.state == STATE_HOLD
    assert "reference refused: poses[10] moves 0.2" in out.reason and "faster than the robot's 0.89 m/s" in out.reason


@pytest.mark.parametrize("dt", [0.01, 0.04, float("nan")])
def test_a_reference_window_not_dt_apart_holds_with_the_reason(dt):
    """The cores read every window as DT apart (the feed-forward velocity, the policy's preview):
    one published with another spacing is refused, its tick held at zero velocity."""
    graph = _running_graph()
    stamp = 1000.0 + 0.02 * graph.k
    graph.loop.on_reference(stamp, TRAJECTORY.window(8.4), dt)
    graph.loop.on_motor_state(stamp, LENGTHS, np.zeros(9), 0.0)
    (out,) = graph.loop.on_tip_pose(stamp, TIP, ROT, 0.005)
    graph.k += 1
    assert out.state == STATE_HOLD and not out.active and not np.any(out.command)
    assert out.reason == f"reference refused: poses {dt:g} s apart, the control period DT is {DT:g} s"
    (out,) = graph.tick()  # the next window is DT apart again
    assert out.state == STATE_RUNNING and out.active
