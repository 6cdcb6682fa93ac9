"""
The real-time command watchdog (de_hw_sim.watchdog): the controller's silence trips it, the
bench's own lateness does not (issue 23: 8 trips in 120 s of a real-time tube run on 2 cores).
"""

import pytest

from de_hw_sim.watchdog import CommandWatchdog
from de_hw_sim.watchdog import MAX_LATE_GRANT

T = 32 / 1024  # the tube bench's block, s
TIMEOUT = 1.5 * T  # the bench's default command_timeout


def answered_until(t):
    """A bench on time with a controller answering each block just after it, up to ``t``."""
    dog = CommandWatchdog(TIMEOUT, T)
    k = 0
    while k * T <= t:
        dog.block_published(k * T)
        dog.command_accepted()
        k += 1
    return dog, (k - 1) * T  # the watchdog and the last block's publication


def test_a_silent_controller_trips_it_one_and_a_half_blocks_after_the_unanswered_block():
    dog, last = answered_until(1.0)
    dog.block_published(last + T)  # this one goes unanswered
    assert not dog.silent(last + T + TIMEOUT)
    assert dog.silent(last + T + TIMEOUT + 1e-6)


def test_a_bench_late_by_itself_is_not_a_silent_controller():
    # the bench's timer fired 2.5 blocks late: nothing went out meanwhile to be answered; timed
    # from the last command (the rule before) this tripped at 1.5 blocks
    dog, last = answered_until(1.0)
    assert not dog.silent(last + 2.5 * T, late=3)
    # its catch-up blocks go out now; their answers may wait in the queue behind this tick
    for k in range(3):
        dog.block_published(last + 2.5 * T)
    assert not dog.silent(last + 2.5 * T + 1e-4, late=1)
    dog.command_accepted()
    assert not dog.silent(last + 3.5 * T)


def test_answers_queued_behind_a_late_tick_get_the_lateness_granted():
    dog, last = answered_until(1.0)
    dog.block_published(last + T)  # answered, but the answer waits behind the late tick
    late_tick = last + T + TIMEOUT + 1.5 * T
    assert not dog.silent(late_tick, late=3)  # 2 blocks behind: 2 blocks granted
    assert dog.silent(late_tick, late=1)  # the same silence on time is the controller's


def test_a_dead_controller_beside_a_bench_that_cannot_keep_up_still_trips():
    dog, last = answered_until(1.0)
    dog.block_published(last + T)
    limit = last + T + TIMEOUT + MAX_LATE_GRANT * T
    assert not dog.silent(limit, late=100)
    assert dog.silent(limit + 1e-6, late=100)


@pytest.mark.parametrize('late', [0, 1])
def test_nothing_published_nothing_to_answer(late):
    dog = CommandWatchdog(TIMEOUT, T)
    assert not dog.silent(1e6, late=late)
