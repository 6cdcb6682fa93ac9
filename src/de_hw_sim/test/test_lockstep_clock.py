"""The bench's block clock: indices, the end of a run and which command answers a block."""

import pytest

from de_hw_sim.lockstep import BlockClock
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.lockstep import LockstepError


def test_blocks_cover_the_stream_without_gaps_and_end_on_time():
    clock = BlockClock(BlockClockConfig(sample_rate=1024.0, block_size=32, duration=2.0))
    spans = []
    while not clock.finished:
        spans.append(clock.advance())
    assert len(spans) == 64
    assert spans[0] == (0, 31) and spans[-1] == (2016, 2047)
    assert all(b[0] == a[1] + 1 for a, b in zip(spans, spans[1:]))


def test_only_the_command_of_the_last_sample_answers():
    clock = BlockClock(BlockClockConfig(block_size=20, sample_rate=20000.0))
    assert not clock.answers(19)  # nothing published yet
    clock.advance()
    assert clock.answers(19)
    assert not clock.answers(18) and not clock.answers(39)


def test_a_duration_that_is_not_a_whole_number_of_blocks_rounds_up():
    assert BlockClockConfig(sample_rate=1000.0, block_size=300, duration=1.0).total_blocks == 4
    assert BlockClockConfig(duration=0.0).total_blocks is None


@pytest.mark.parametrize('kwargs, match', [({'block_size': 0}, 'block_size'),
                                           ({'sample_rate': 0.0}, 'sample_rate'),
                                           ({'duration': -1.0}, 'duration')])
def test_bad_timing_is_refused(kwargs, match):
    with pytest.raises(LockstepError, match=match):
        BlockClockConfig(**kwargs)
