"""StampGuard: accept, refuse ahead / back / repeated, resynchronise after N consistent."""

import pytest

from de_node_common.stamp_guard import StampGuard
from de_node_common.stamp_guard import StampGuardError

MS = 1_000_000  # ns
DT = 31_250_000  # ns: one 32-sample block at 1024 Hz


def test_first_stamp_and_steps_up_to_max_step_are_accepted():
    g = StampGuard(max_step=1000 * MS)
    first = g.check(5 * 10**9)
    assert first.accepted and first.step is None and not first.resynced
    for k in range(1, 4):
        v = g.check(5 * 10**9 + k * DT)
        assert v.accepted and v.step == DT and v.reason == ''
    edge = g.check(g.last + 1000 * MS)  # exactly max_step
    assert edge.accepted and edge.step == 1000 * MS
    assert (g.accepted, g.refused, g.resyncs) == (5, 0, 0)


def test_a_stamp_far_ahead_is_refused_and_changes_nothing():
    g = StampGuard(max_step=1000 * MS)
    for k in range(4):
        g.check(k * DT)
    v = g.check(3 * DT + 10**14)  # 1e5 s ahead
    assert not v.accepted and v.step is None
    assert 'ahead' in v.reason and '100000 s' in v.reason and 'at most 1 s' in v.reason
    assert g.last == 3 * DT and g.refused == 1
    # the stream goes on where it was: the next block is one step on
    nxt = g.check(4 * DT)
    assert nxt.accepted and nxt.step == DT
    # one tick more than max_step is refused
    assert not g.check(4 * DT + 1000 * MS + 1).accepted


@pytest.mark.parametrize('offset, word', [(0, 'repeats'), (-DT, 'behind'),
                                          (-10**12, 'behind')])
def test_a_stamp_that_repeats_or_goes_back_is_refused(offset, word):
    g = StampGuard(max_step=1000 * MS)
    g.check(10**13)
    g.check(10**13 + DT)
    v = g.check(10**13 + DT + offset)
    assert not v.accepted and word in v.reason
    assert g.last == 10**13 + DT and g.refused == 1


def test_n_consistent_refused_stamps_are_a_new_time_base():
    g = StampGuard(max_step=1000 * MS, resync_count=3)
    for k in range(10):
        g.check(1000 * 10**9 + k * DT)  # the stream at ~1000 s
    old = g.last
    # the bench restarts: stamps from 0 again, one block apart
    a, b, c = (g.check(k * DT) for k in range(3))
    assert not a.accepted and a.run == 1
    assert not b.accepted and b.run == 2
    assert c.accepted and c.resynced and c.step == DT  # the period in the new time base
    assert 'time base changed' in c.reason and '3 stamps in a row' in c.reason
    assert g.last == 2 * DT != old and g.resyncs == 1 and g.refused == 2
    d = g.check(3 * DT)
    assert d.accepted and not d.resynced and d.step == DT


def test_a_forward_jump_of_the_time_base_is_also_followed():
    g = StampGuard(max_step=100 * MS, resync_count=2)
    g.check(0)
    g.check(DT)
    assert not g.check(60 * 10**9).accepted  # resumes 60 s later
    v = g.check(60 * 10**9 + DT)
    assert v.accepted and v.resynced and v.step == DT and g.last == 60 * 10**9 + DT


def test_inconsistent_refused_stamps_never_resynchronise():
    g = StampGuard(max_step=1000 * MS, resync_count=3)
    g.check(0)
    g.check(DT)
    # alternately the old stamp repeated and stamps far ahead (each 10 s past the last)
    for k in range(50):
        v = g.check(DT if k % 2 == 0 else 10**14 + k * 10 * 10**9)
        assert not v.accepted and v.run == 1
    # repeated stamps are not "advancing" either: the same stale stamp over and over
    for _ in range(10):
        assert not g.check(0).accepted
    assert g.last == DT and g.resyncs == 0 and g.refused == 60


def test_an_accepted_stamp_breaks_a_run():
    g = StampGuard(max_step=1000 * MS, resync_count=3)
    g.check(100 * 10**9)
    assert not g.check(0).accepted
    assert not g.check(DT).accepted  # run of 2
    assert g.check(100 * 10**9 + DT).accepted  # the live stream: the run is over
    v = g.check(2 * DT)  # would have been the third of the run
    assert not v.accepted and v.run == 1


def test_judge_does_not_record_and_commit_does():
    g = StampGuard(max_step=10, resync_count=2, unit='samples', ticks_per_unit=1.0)
    g.check(0)
    v = g.judge(10**6)
    assert not v.accepted and '1e+06 samples ahead' in v.reason
    assert g.refused == 0 and g.last == 0
    g.commit(10**6, v)
    assert g.refused == 1
    w = g.judge(10**6 + 5)
    assert w.accepted and w.resynced and w.step == 5 and g.last == 0
    g.commit(10**6 + 5, w)
    assert g.last == 10**6 + 5 and g.resyncs == 1


def test_reset_forgets_the_stream():
    g = StampGuard(max_step=10)
    g.check(0)
    g.reset()
    v = g.check(10**9)
    assert v.accepted and v.step is None and g.accepted == 2


@pytest.mark.parametrize('kwargs, match', [
    ({'max_step': 0}, 'max_step'), ({'max_step': -5}, 'max_step'),
    ({'max_step': 10, 'resync_count': 1}, 'resync_count'),
    ({'max_step': 10, 'ticks_per_unit': 0.0}, 'ticks_per_unit')])
def test_bad_settings_are_refused_naming_them(kwargs, match):
    with pytest.raises(StampGuardError, match=match):
        StampGuard(**kwargs)


def test_block_guard_refuses_a_last_index_beyond_uint64_and_keeps_both_times():
    from de_node_common.stamp_guard import BlockGuard
    from de_node_common.stamp_guard import UINT64_MAX

    g = BlockGuard(max_step=1.0, resync_count=3, sample_rate=1024.0)
    top = UINT64_MAX - 95  # blocks of 32 up to the last uint64 index
    for k in range(3):
        assert g.check(k * DT, top + 32 * k + 31).accepted
    assert g.indices.last == UINT64_MAX
    beyond = g.check(3 * DT, UINT64_MAX + 22)
    assert not beyond.accepted and beyond.refusals[0][0] == 'index'
    assert 'uint64' in beyond.refusals[0][1]
    assert (g.stamps.last, g.indices.last) == (2 * DT, UINT64_MAX)
    assert g.stamps.refused == g.indices.refused == 0  # it entered neither guard


def test_block_guard_records_a_refusal_only_in_the_guard_that_refused():
    from de_node_common.stamp_guard import BlockGuard

    g = BlockGuard(max_step=1.0, resync_count=3, sample_rate=1024.0)
    for k in range(3):
        g.check(k * DT, 32 * k + 31)
    far = g.check(3 * DT, 2**62)  # stamp fine, index far ahead
    assert not far.accepted and [name for name, _ in far.refusals] == ['index']
    assert g.stamps.last == 2 * DT  # the live block of the same stamp is still next
    live = g.check(3 * DT, 127)
    assert live.accepted and not live.index_resynced
    for k in range(4, 6):  # the indices jump for good, time goes on: the third is the base
        assert not g.check(k * DT, 10**12 + 32 * k + 31).accepted
    moved = g.check(6 * DT, 10**12 + 32 * 6 + 31)
    assert moved.accepted and moved.index_resynced and 'resynchronised' in moved.resync
