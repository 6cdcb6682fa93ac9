"""The real-time command watchdog times the controller's silence, not the bench's lateness."""

import pytest

from de_hw_sim.watchdog import CommandWatchdog
from de_hw_sim.watchdog import HOLD
from de_hw_sim.watchdog import LOOK_AGAIN
from de_hw_sim.watchdog import TRIP

PERIOD = 0.03125  # s, the tube bench's block


def watchdog() -> CommandWatchdog:
    dog = CommandWatchdog(timeout=1.5 * PERIOD, grace=0.5 * PERIOD, late_after=0.1 * PERIOD)
    dog.start(0.0)
    return dog


def test_an_on_time_bench_trips_as_soon_as_the_silence_passes_the_timeout():
    dog = watchdog()
    assert dog.verdict(1.4 * PERIOD, lateness=0.0) == HOLD
    assert dog.verdict(2.0 * PERIOD, lateness=0.0) == TRIP
    assert dog.trips == 1 and dog.tripped
    assert dog.verdict(3.0 * PERIOD, lateness=0.0) == HOLD  # tripped: one trip, not one per tick
    assert dog.trips == 1


def test_a_late_bench_looks_again_and_a_command_read_meanwhile_is_no_trip():
    # was: a bench held up 47 ms by a process start tripped on the command waiting in its queue
    dog = watchdog()
    assert dog.verdict(2.5 * PERIOD, lateness=1.5 * PERIOD) == LOOK_AGAIN
    dog.heard(2.5 * PERIOD + 0.001)  # the command that waited was read
    assert dog.verdict(2.5 * PERIOD + 0.0015, lateness=1.5 * PERIOD) == HOLD
    assert dog.trips == 0 and dog.second_looks == 1


def test_a_dead_controller_trips_a_late_bench_after_the_grace_at_most():
    dog = watchdog()
    t = 2.5 * PERIOD
    assert dog.verdict(t, lateness=PERIOD) == LOOK_AGAIN
    assert dog.verdict(t + 0.4 * PERIOD, lateness=PERIOD) == LOOK_AGAIN
    assert dog.verdict(t + 0.5 * PERIOD, lateness=PERIOD) == TRIP
    assert dog.trips == 1


def test_a_command_releases_the_trip_and_restarts_the_timing():
    dog = watchdog()
    assert dog.verdict(2.0 * PERIOD, lateness=0.0) == TRIP
    assert dog.heard(2.1 * PERIOD) is True
    assert not dog.tripped
    assert dog.verdict(3.5 * PERIOD, lateness=0.0) == HOLD
    assert dog.verdict(3.7 * PERIOD, lateness=0.0) == TRIP
    assert dog.trips == 2


@pytest.mark.parametrize('field, value', [('timeout', 0.0), ('timeout', float('nan')),
                                          ('grace', -1.0), ('late_after', float('inf'))])
def test_a_timing_that_cannot_work_is_refused(field, value):
    kwargs = {'timeout': 0.01, field: value}
    with pytest.raises(ValueError, match=field):
        CommandWatchdog(**kwargs)
