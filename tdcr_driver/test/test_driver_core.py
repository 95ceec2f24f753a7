"""The driver's safety rules, without ROS and without sleeping (time is passed in)."""

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import SECTIONS, U_MAX
from tdcr_driver import driver_core as dc
from tdcr_driver.driver_core import DriverCore, PeriodicSchedule

GOOD = np.array([2.0, -1.0, -1.0, 0.5, -0.25, -0.25, 0.0, 1.0, -1.0]) * 1e-3
CTRL, ROGUE, OTHER = "c" * 32, "e" * 32, "f" * 32  # sender ids (endpoint GIDs in hex)


def running_core(now=0.0, **options):
    core = DriverCore(**options)
    core.set_enabled(True, now)
    core.set_command_publishers({CTRL: "/tdcr/controller"})
    core.set_live_publishers(1, now)
    assert core.submit_command(GOOD, now, CTRL).accepted
    assert "following" in core.tick(now).events[0].message  # and the events so far are taken
    return core


def test_motors_stay_still_until_enabled_and_commanded():
    core = DriverCore()
    core.set_command_publishers({CTRL: "/tdcr/controller"})
    core.submit_command(GOOD, 0.0, CTRL)
    out = core.tick(0.01)
    assert out.stopped and out.stop_reason == dc.NOT_ENABLED and not np.any(out.velocity)
    core.set_enabled(True, 0.02)
    # The command from before the enable does not count.
    out = core.tick(0.02)
    assert out.stop_reason == dc.WATCHDOG and not np.any(out.velocity) and out.command_age == np.inf
    core.submit_command(GOOD, 0.03, CTRL)
    out = core.tick(0.04)
    assert not out.stopped and out.stop_reason == dc.RUNNING
    np.testing.assert_allclose(out.velocity, GOOD)
    assert out.command_age == pytest.approx(0.01)


def test_disable_stops_immediately():
    core = running_core()
    core.set_enabled(False, 0.01)
    out = core.tick(0.01)
    assert out.stop_reason == dc.NOT_ENABLED and not np.any(out.velocity)


def test_watchdog_trips_after_timeout_and_reports_once():
    core = running_core(command_timeout=0.1)
    assert not core.tick(0.1).stopped  # exactly at the timeout: still fresh
    first = core.tick(0.1001)
    assert first.stop_reason == dc.WATCHDOG and not np.any(first.velocity)
    assert [e.level for e in first.events] == ["warn"] and "watchdog" in first.events[0].message
    later = [core.tick(0.12 + 0.02 * k) for k in range(20)]
    assert all(o.stop_reason == dc.WATCHDOG and not o.events for o in later)
    core.submit_command(GOOD, 0.6, CTRL)
    resumed = core.tick(0.61)
    assert not resumed.stopped and [e.message for e in resumed.events] == ["watchdog: commands resumed"]
    assert core.tick(0.8).events[0].level == "warn"  # a second trip is a second event


def test_configurable_timeout():
    core = running_core(command_timeout=0.5)
    assert not core.tick(0.45).stopped
    assert core.tick(0.51).stop_reason == dc.WATCHDOG


def test_no_command_after_enable_is_a_stop_but_not_a_trip():
    core = DriverCore()
    core.set_enabled(True, 0.0)
    out = core.tick(1.0)
    assert out.stop_reason == dc.WATCHDOG and not out.events


@pytest.mark.parametrize("bad, code", [
    ([np.nan] + [0.0] * 8, dc.NOT_FINITE),
    ([0.0] * 4 + [np.inf] + [0.0] * 4, dc.NOT_FINITE),
    ([0.0] * 8 + [-np.inf], dc.NOT_FINITE),
    ([0.0] * 8, dc.WRONG_LENGTH),
    ([0.0] * 10, dc.WRONG_LENGTH),
    ([[0.0] * 9], dc.WRONG_LENGTH),
    ([], dc.WRONG_LENGTH),
    ("fast", dc.WRONG_LENGTH),
    ([[0.0, 1.0], [2.0]], dc.WRONG_LENGTH),
])
def test_bad_commands_are_refused_and_stop_the_motors(bad, code):
    core = running_core()
    result = core.submit_command(bad, 0.01, CTRL)
    assert not result.accepted and result.error == code and result.message
    out = core.tick(0.02)
    assert out.stop_reason == dc.BAD_COMMAND and not np.any(out.velocity)
    # It stays stopped (the previous good command is not reused) until a valid command arrives.
    assert core.tick(0.05).stop_reason == dc.BAD_COMMAND
    assert core.submit_command(GOOD, 0.06, CTRL).accepted
    out = core.tick(0.07)
    assert not out.stopped and any("valid commands again" in e.message for e in out.events)
    assert core.refused_count == 1


def test_constraint_is_applied_again():
    core = running_core()
    raw = np.array([30.0, 0.0, 0.0, 1.0, 1.0, 1.0, -5.0, 0.0, 0.0]) * 1e-3  # neither zero-sum nor bounded
    result = core.submit_command(raw, 0.01, CTRL)
    assert result.accepted and result.correction > 1e-3
    out = core.tick(0.02)
    np.testing.assert_allclose(out.velocity, apply_constraint(raw))
    for section in SECTIONS:
        assert abs(out.velocity[list(section)].sum()) < 1e-15
    assert np.max(np.abs(out.velocity)) <= U_MAX + 1e-15
    # An already constrained command passes unchanged.
    assert core.submit_command(GOOD, 0.03, CTRL).correction < 1e-15


def test_lower_u_max_and_clip_mode():
    core = running_core(u_max=1e-3, constraint_mode="clip")
    core.submit_command(np.array([3.0, 0, 0, 0, 0, 0, 0, 0, 0]) * 1e-3, 0.01, CTRL)
    out = core.tick(0.02)
    np.testing.assert_allclose(out.velocity[:3], [1e-3, -1e-3, -1e-3])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=0, max_size=12))
def test_any_input_gives_a_safe_velocity(values):
    core = running_core()
    core.submit_command(values, 0.01, CTRL)
    out = core.tick(0.02)
    assert out.velocity.shape == (9,) and np.all(np.isfinite(out.velocity))
    assert np.max(np.abs(out.velocity)) <= U_MAX * (1 + 1e-12)
    for section in SECTIONS:
        assert abs(out.velocity[list(section)].sum()) <= 1e-12 * U_MAX
    assert out.stopped == (out.stop_reason != dc.RUNNING)


def test_multiple_live_publishers_stop_and_are_named_once():
    core = running_core()
    core.set_command_publishers({CTRL: "/tdcr/jacobian_controller", OTHER: "/tdcr/neural_controller"})
    core.set_live_publishers(2, 0.01)
    out = core.tick(0.01)
    assert out.stop_reason == dc.MULTIPLE_PUBLISHERS and not np.any(out.velocity)
    assert len(out.events) == 1 and "/tdcr/jacobian_controller" in out.events[0].message
    assert core.command_publishers == ("/tdcr/jacobian_controller", "/tdcr/neural_controller")
    core.submit_command(GOOD, 0.02, CTRL)  # accepted, but not applied while two publishers are live
    assert core.tick(0.03).stop_reason == dc.MULTIPLE_PUBLISHERS
    core.set_command_publishers({OTHER: "/tdcr/neural_controller"})
    core.set_live_publishers(1, 0.04)
    out = core.tick(0.04)
    # Commands received during the conflict are not trusted: wait for a fresh one, and the
    # publisher that left is not followed any more: the one left is.
    assert out.stop_reason == dc.WATCHDOG and any("single command publisher" in e.message for e in out.events)
    assert core.submit_command(GOOD, 0.05, OTHER).accepted
    assert not core.tick(0.06).stopped and core.followed == "/tdcr/neural_controller"


def test_same_publishers_in_another_order_is_no_event():
    core = running_core()
    core.set_command_publishers({CTRL: "/b", OTHER: "/a"})
    core.tick(0.01)
    core.set_command_publishers({OTHER: "/a", CTRL: "/b"})
    assert not core.tick(0.02).events


def test_two_live_publishers_under_one_node_name_conflict():
    core = running_core()
    core.set_command_publishers({CTRL: "/tdcr/jacobian_controller", OTHER: "/tdcr/jacobian_controller"})
    core.set_live_publishers(2, 0.01)
    out = core.tick(0.01)
    assert out.stop_reason == dc.MULTIPLE_PUBLISHERS and not np.any(out.velocity)
    assert core.command_publishers == ("/tdcr/jacobian_controller", "/tdcr/jacobian_controller")


@pytest.mark.parametrize("sender", [ROGUE, None], ids=["unknown claim", "no claim"])
def test_a_command_from_another_sender_is_never_applied_and_names_the_intruder(sender):
    core = running_core()
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/rogue"})
    result = core.submit_command(GOOD * 10, 0.01, sender)
    assert not result.accepted and result.error == dc.NOT_FOLLOWED
    out = core.tick(0.015)  # the first tick after it: zero, not the rogue's and not the last good one
    assert out.stop_reason == dc.MULTIPLE_PUBLISHERS and not np.any(out.velocity)
    assert [e.level for e in out.events] == ["error"] and "/tdcr/rogue" in out.events[0].message
    assert "/tdcr/rogue" in core.intruder and core.followed == "/tdcr/controller"
    core.submit_command(GOOD, 0.02, CTRL)  # the followed one: still stopped until the intruder is gone
    assert core.tick(0.03).stop_reason == dc.MULTIPLE_PUBLISHERS
    core.set_command_publishers({CTRL: "/tdcr/controller"})
    assert core.tick(0.04).stop_reason == dc.WATCHDOG  # a fresh command of the followed one is needed
    core.submit_command(GOOD, 0.05, CTRL)
    out = core.tick(0.06)
    assert not out.stopped and "/tdcr/rogue" in core.intruder  # named until the next enable
    np.testing.assert_allclose(out.velocity, GOOD)
    core.set_enabled(False, 0.07)
    core.set_enabled(True, 0.08)
    assert core.intruder == ""


def test_a_known_publisher_is_refused_while_another_is_followed():
    core = running_core()
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/other"})
    assert core.submit_command(GOOD, 0.01, OTHER).error == dc.NOT_FOLLOWED
    assert core.intruder == "/tdcr/other" and not np.any(core.tick(0.02).velocity)


def test_nobody_is_followed_while_two_are_live_and_a_stranger_is_never_followed():
    core = DriverCore()
    core.set_enabled(True, 0.0)
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/other"})
    core.set_live_publishers(2, 0.0)
    assert core.submit_command(GOOD, 0.01, CTRL).error == dc.NOT_FOLLOWED
    assert core.followed == "" and core.tick(0.02).stop_reason == dc.MULTIPLE_PUBLISHERS
    core.set_live_publishers(1, 0.03)
    assert core.submit_command(GOOD, 0.04, ROGUE).error == dc.NOT_FOLLOWED  # not in the graph
    assert core.followed == "" and not np.any(core.tick(0.05).velocity)


def test_a_killed_publisher_is_dropped_when_its_liveliness_lapses_and_the_restarted_one_is_followed():
    core = running_core(liveliness_lease=1.0)
    core.set_live_publishers(0, 1.0)  # killed at 0.0: its lease lapsed
    assert core.followed == "" and core.tick(1.0).stop_reason == dc.WATCHDOG
    # DDS still lists the dead endpoint next to the restarted one (same node name) for ~20 s.
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/controller"})
    core.set_live_publishers(1, 2.0)
    assert core.submit_command(GOOD, 2.01, OTHER).accepted
    out = core.tick(2.02)
    assert not out.stopped and core.followed == "/tdcr/controller"
    assert core.submit_command(GOOD, 2.03, CTRL).error == dc.NOT_FOLLOWED  # the dead one's id: never


def test_a_restart_within_the_lease_conflicts_until_the_dead_publisher_lapses():
    core = running_core(liveliness_lease=1.0)
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/controller"})
    core.set_live_publishers(2, 0.5)  # restarted 0.5 s after the kill: both live
    assert core.submit_command(GOOD, 0.6, OTHER).error == dc.NOT_FOLLOWED
    assert core.tick(0.6).stop_reason == dc.MULTIPLE_PUBLISHERS
    core.set_live_publishers(1, 1.0)  # the dead one lapses; the followed one has been silent 1 s
    assert core.followed == ""
    assert core.submit_command(GOOD, 1.05, OTHER).accepted and not core.tick(1.06).stopped


def test_a_live_followed_publisher_stays_followed_when_another_lapses():
    core = running_core(liveliness_lease=1.0)
    core.set_command_publishers({CTRL: "/tdcr/controller", OTHER: "/tdcr/other"})
    core.set_live_publishers(2, 0.1)
    core.submit_command(GOOD, 0.5, CTRL)
    core.set_live_publishers(1, 1.0)  # the followed one sent 0.5 s ago: it is the live one
    assert core.followed == "/tdcr/controller"
    assert core.submit_command(GOOD, 1.01, OTHER).error == dc.NOT_FOLLOWED


def test_a_command_near_the_float_limit_is_constrained_to_finite_velocities():
    core = running_core()
    assert core.submit_command(np.array([1.7e308, 1.7e308, -1.7e308] * 3), 0.01, CTRL).accepted
    out = core.tick(0.02)
    assert not out.stopped and np.all(np.isfinite(out.velocity))
    assert np.max(np.abs(out.velocity)) == pytest.approx(U_MAX)
    for section in SECTIONS:
        assert abs(out.velocity[list(section)].sum()) <= 1e-12 * U_MAX


def test_backend_error_latches_until_reenabled():
    core = running_core()
    core.report_backend_error("timeout")
    core.report_backend_error("timeout again")
    out = core.tick(0.01)
    assert out.stop_reason == dc.BACKEND_ERROR and len(out.events) == 1
    core.submit_command(GOOD, 0.02, CTRL)
    assert core.tick(0.03).stop_reason == dc.BACKEND_ERROR
    core.set_enabled(False, 0.04)
    assert core.tick(0.04).stop_reason == dc.BACKEND_ERROR
    core.set_enabled(True, 0.05)
    assert core.backend_error is None
    core.submit_command(GOOD, 0.06, CTRL)
    assert not core.tick(0.07).stopped


def test_stop_reason_priority():
    core = running_core()
    core.set_live_publishers(2, 0.0)
    core.submit_command([np.nan] * 9, 0.01, CTRL)
    assert core.tick(0.5).stop_reason == dc.MULTIPLE_PUBLISHERS
    core.set_enabled(False, 0.5)
    assert core.tick(0.5).stop_reason == dc.NOT_ENABLED
    core.report_backend_error("x")
    assert core.tick(0.5).stop_reason == dc.BACKEND_ERROR
    core.shutdown()
    assert core.tick(0.5).stop_reason == dc.SHUTDOWN


def test_shutdown_is_final():
    core = running_core()
    core.shutdown()
    core.submit_command(GOOD, 0.01, CTRL)
    out = core.tick(0.02)
    assert out.stop_reason == dc.SHUTDOWN and not np.any(out.velocity)
    with pytest.raises(RuntimeError):
        core.set_enabled(True, 0.03)


def test_every_stop_reason_is_a_driver_status_value():
    text = (Path(__file__).resolve().parents[2] / "tdcr_msgs" / "msg" / "DriverStatus.msg").read_text()
    comment = text[text.index("# Why the motors are stopped"):text.index("string stop_reason")]
    assert set(dc.STOP_REASONS) == set(re.findall(r'"([a-z_]*)"', comment))


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError):
        DriverCore(command_timeout=0.0)
    with pytest.raises(ValueError):
        DriverCore(command_timeout=float("inf"))
    with pytest.raises(ValueError):
        DriverCore(command_timeout=1.5)
    with pytest.raises(ValueError):
        DriverCore(u_max=2 * U_MAX)
    with pytest.raises(ValueError):
        DriverCore(constraint_mode="scale")


def test_periodic_schedule_keeps_the_grid_and_skips_lost_periods():
    schedule = PeriodicSchedule(0.02, start=10.0)
    assert schedule.advance(10.001) == pytest.approx(10.02)
    assert schedule.advance(10.035) == pytest.approx(10.04)  # late but within the period: no skip
    # Lost 10.06 and 10.08; 10.10 is less than a period ago, so it runs at once.
    assert schedule.advance(10.105) == pytest.approx(10.10)
    assert schedule.skipped == 2
    assert schedule.advance(10.106) == pytest.approx(10.12)


def test_tick_timing_covers_the_whole_run():
    from tdcr_driver.driver_core import TickTiming

    timing, period = TickTiming(), 0.02
    starts = np.arange(10_000) * period + 0.001  # 1 ms late, on the grid
    starts[5] += 3.0  # one stall early in the run, then 9994 good ticks
    for k, start in enumerate(starts):
        timing.record(start, k * period, period)
    stats = timing.summary()
    assert stats["ticks"] == 10_000
    assert stats["lateness_max"] == pytest.approx(3.001)  # still seen after thousands of ticks
    assert stats["period_error_max"] == pytest.approx(3.0)
    assert stats["lateness_p50"] == pytest.approx(0.001, abs=TickTiming.BIN)
    assert stats["period_error_p99"] <= TickTiming.BIN
