"""The recorder's policy without a node: the time base, the held messages, the stop report."""

from types import SimpleNamespace

import pytest

from de_bringup.nodes.recording_policy import bench_info
from de_bringup.nodes.recording_policy import bench_node
from de_bringup.nodes.recording_policy import check_request
from de_bringup.nodes.recording_policy import stop_report
from de_bringup.nodes.recording_policy import TimeBase


class Clocks:
    """System and steady time a test moves by hand, ns."""

    def __init__(self) -> None:
        self.system = 1_000
        self.steady = 0

    def time_base(self, stamps: str, has_clock: bool = True, clock_wait: float = 5.0):
        return TimeBase(stamps, has_clock, clock_wait, lambda: self.system, lambda: self.steady)


def test_auto_holds_until_the_first_clock_and_stamps_what_came_before_with_it():
    clocks = Clocks()
    time = clocks.time_base('auto')
    assert time.receive('/act1/setpoint', b'a').writes == []
    assert time.receive('/act1/voltage', b'b').writes == []
    step = time.receive('/act1/clock', b'c', clock=7_000)
    assert step.settled == 'sim'
    assert step.writes == [('/act1/setpoint', 7_000, b'a'), ('/act1/voltage', 7_000, b'b'),
                           ('/act1/clock', 7_000, b'c')]
    assert '2 message(s) received before it written at the first clock' in step.info
    assert time.receive('/act1/voltage', b'd').writes == [('/act1/voltage', 7_000, b'd')]


def test_the_nodes_reports_before_the_bench_runs_do_not_start_clock_wait():
    # nodes up before a hand-started bench report on /diagnostics once a second: a bag of
    # such a rig was in system time although its /clock came (clock_wait ran out on reports)
    clocks = Clocks()
    time = clocks.time_base('auto', clock_wait=1.0)
    for _ in range(5):
        assert time.receive('/diagnostics', b'r').writes == []
        clocks.steady += 1_000_000_000
    assert time.base is None
    step = time.receive('/clock', b'c', clock=3_000)
    assert step.settled == 'sim' and step.writes[0] == ('/diagnostics', 3_000, b'r')


def test_auto_without_a_clock_within_clock_wait_is_system_time_and_warns_of_a_late_clock():
    clocks = Clocks()
    time = clocks.time_base('auto', clock_wait=1.0)
    time.receive('/setpoint', b'a')  # a rig input: it does not start the wait
    clocks.steady = 5 * 10**9
    assert not time.check_clock_wait().settled
    clocks.system = 2_000
    time.receive('/voltage', b'b')
    clocks.steady += 10**9
    step = time.check_clock_wait()
    assert step.settled == 'system'
    assert step.writes == [('/setpoint', 1_000, b'a'), ('/voltage', 2_000, b'b')]
    assert 'no /clock within clock_wait (1 s)' in step.info
    late = time.receive('/clock', b'c', clock=9)
    assert late.writes == [('/clock', 2_000, b'c')] and 'settled on system time' in late.warning
    assert not time.receive('/clock', b'c', clock=10).warning  # said once


def test_sim_stamps_start_at_zero_and_a_bag_without_a_clock_is_system_time():
    clocks = Clocks()
    assert clocks.time_base('sim').receive('/voltage', b'a').writes == [('/voltage', 0, b'a')]
    assert clocks.time_base('auto', has_clock=False).base == 'system'


def test_the_request_is_checked_before_a_bag_is_made():
    with pytest.raises(ValueError, match='stamps must be auto, sim or system'):
        check_request('wall', 'mcap', ['voltage'])
    with pytest.raises(ValueError, match='storage must be one of'):
        check_request('auto', 'zip', ['voltage'])
    with pytest.raises(ValueError, match='topics is empty'):
        check_request('auto', 'mcap', [])


def test_the_bench_is_the_node_named_bench_and_keeps_the_ratings_it_declares():
    assert bench_node([('/act1', 'lab_driver'), ('/act1', 'bench')]) == '/act1/bench'
    assert bench_node([('/', 'b_driver'), ('/', 'a_driver')]) == '/a_driver'
    assert bench_node([]) is None
    info = bench_info([['tube'], ['hv_amplifier'], [1024.0], [5000.0], []])
    assert info == {'transducer': 'tube', 'power_stage': 'hv_amplifier', 'sample_rate': 1024.0,
                    'rated_voltage': 5000.0}


def test_the_stop_report_says_what_is_kept():
    writer = SimpleNamespace(counts={'/voltage': 3, '/current': 2}, kept_end_ns=1_500_000_000,
                             path='bags/x', stopped='bags/x: disk is full', segment_duration=1.0,
                             segments=2, stop_note='')
    assert stop_report(writer) == (
        'bags/x: disk is full; the 5 message(s) written before (stamped up to 1.500 s) are '
        'kept in 2 closed segment(s), readable, metadata.yaml written')
    writer.stopped, writer.stop_note, writer.segment_duration = 'no space', 'open segment', 0.0
    assert stop_report(writer).startswith('no space; bags/x: the 5 message(s)')
    assert stop_report(writer).endswith('(open segment: de_bag recover bags/x reads them)')
