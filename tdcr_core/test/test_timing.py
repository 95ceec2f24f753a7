"""The one-tick rule and the driver's deadline monitor."""

import math

from tdcr_core.timing import COMMAND_DELAY_TICKS, DeadlineMonitor, applied_from

TICK = 20_000_000  # [ns]


def test_the_answer_to_tick_k_is_applied_from_tick_k_plus_one():
    assert COMMAND_DELAY_TICKS == 1
    assert applied_from(7) == 8


def test_a_command_after_the_next_tick_is_a_miss_and_its_delay_is_measured():
    monitor = DeadlineMonitor()
    assert not monitor.tick(0, expecting=True)  # nothing is due at the first tick
    monitor.command(0, 8_000_000)
    assert not monitor.tick(TICK, expecting=True)
    assert math.isclose(monitor.delay, 0.008)
    assert monitor.tick(2 * TICK, expecting=True)  # the answer to tick 1 has not come
    assert monitor.misses == 1 and monitor.last_miss_ns == 2 * TICK
    monitor.command(TICK, 2 * TICK + 5_000_000)  # it comes late: 25 ms after its tick
    assert math.isclose(monitor.delay, 0.025) and math.isclose(monitor.delay_max, 0.025)
    monitor.command(2 * TICK, 2 * TICK + 9_000_000)
    assert not monitor.tick(3 * TICK, expecting=True)
    assert monitor.misses == 1 and math.isclose(monitor.delay_max, 0.025)


def test_no_misses_while_no_answers_are_expected():
    monitor = DeadlineMonitor()
    for k in range(5):
        assert not monitor.tick(k * TICK, expecting=False)
    assert monitor.misses == 0 and math.isnan(monitor.delay)
    monitor.command(123, 456)  # a stamp that is no tick of this run: no delay
    assert math.isnan(monitor.delay)
