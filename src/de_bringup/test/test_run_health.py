"""
The real-time health of a run, judged without ROS: the bench's counters on ``/diagnostics``,
the blocks missing from the ``voltage`` stream, the health line and the fallback verdict (de_run
exit 3).
"""

from diagnostic_msgs.msg import KeyValue

from de_bringup.graph.health import BlockGaps
from de_bringup.graph.health import counts_during
from de_bringup.graph.health import EXIT_FALLBACK
from de_bringup.graph.health import judge
from de_bringup.graph.health import parse_counters


def values(**pairs):
    """A DiagnosticStatus's values as NodeStatus or a driver publishes them: strings."""
    return [KeyValue(key=k, value=str(v)) for k, v in pairs.items()]


def status(**counts):
    """The counters of a bench's report as the runner reads them."""
    return parse_counters(values(**counts))


def stream(*first_indices, size=32):
    gaps = BlockGaps()
    for first in first_indices:
        gaps.see(first, size)
    return gaps


def test_the_counters_are_the_whole_numbers_of_a_report():
    assert parse_counters(values(blocks=320, watchdog_trips=2)) == {'blocks': 320,
                                                                    'watchdog_trips': 2}
    assert parse_counters([]) == {}
    # a value that is no whole number >= 0 is no count: left out, the others kept
    assert parse_counters(values(blocks=3, late=-1, x=1.5, y=True, z='many', t='1e3',
                                 u='', v='٣')) == {'blocks': 3}
    assert parse_counters(values(blocks=' 7 ')) == {'blocks': 7}


def test_a_run_counts_what_the_bench_counted_after_its_start():
    before = {'blocks': 1000, 'watchdog_trips': 4}
    after = {'blocks': 1320, 'watchdog_trips': 4, 'blocks_late': 2}
    assert counts_during(before, after) == {'blocks': 320, 'watchdog_trips': 0,
                                            'blocks_late': 2}
    assert counts_during(None, after) == after  # a fresh bench
    assert counts_during(before, None) is None  # nothing reported after the start
    # a bench restarted during the run counts from zero again
    assert counts_during({'blocks': 5000}, {'blocks': 40}) == {'blocks': 40}


def test_lost_blocks_are_gaps_in_first_index():
    assert stream(0, 32, 64, 96).lost == 0
    gaps = stream(0, 32, 128, 160)  # 64 and 96 missing
    assert (gaps.lost, gaps.lost_samples, gaps.received) == (2, 64, 4)
    # a partial gap is a block lost; a restarted stream (back to 0) is no loss
    assert stream(0, 32, 70).lost == 1
    restarted = stream(0, 32, 64, 0, 32)
    assert (restarted.lost, restarted.restarts) == (0, 1)
    # counting from the run's start keeps the position: the next gap is still seen
    gaps = stream(0, 32)
    gaps.reset_counts()
    gaps.see(96, 32)
    assert (gaps.lost, gaps.received) == (1, 1)
    total = BlockGaps.total([stream(0, 64), stream(0, 32)])
    assert (total.lost, total.received) == (1, 4)


def test_a_clean_real_time_run_is_healthy_and_says_so_in_one_line():
    health = judge(counts_during(None, status(blocks=320)), stream(0, 32))
    assert not health.fell_back and health.reasons() == []
    assert health.line() == ('real-time health: 320 blocks, 0 late, 0 watchdog trip(s), '
                             '0 block(s) at the safe command (0 % of the time), '
                             '0 lost block(s)')
    assert health.as_dict()['fell_back'] is False


def test_watchdog_trips_safe_blocks_or_lost_blocks_are_a_fallback():
    cases = {
        'trips': (status(blocks=1000, watchdog_trips=3, safe_blocks=40), stream(0, 32)),
        'lost': (status(blocks=1000), stream(0, 32, 96)),
    }
    trips = judge(cases['trips'][0], cases['trips'][1])
    assert trips.fell_back
    assert trips.reasons() == ['3 watchdog trip(s)', '40 block(s) at the safe command']
    assert '40 block(s) at the safe command (4 % of the time)' in trips.line()
    assert abs(trips.safe_fraction - 0.04) < 1e-12
    lost = judge(cases['lost'][0], cases['lost'][1])
    assert lost.fell_back and lost.reasons() == ['1 lost block(s)']
    # late blocks alone: the loop kept its commands, no fallback
    late = judge(status(blocks=1000, blocks_late=12), stream(0, 32))
    assert not late.fell_back and ', 12 late,' in late.line()
    assert EXIT_FALLBACK == 3


def test_what_no_one_reported_is_unknown_not_zero():
    # no status at all: the runner's own counts only
    health = judge(None, stream(0, 32, 64))
    assert (health.blocks, health.late, health.watchdog_trips, health.safe_blocks) == (
        3, None, None, None)
    line = health.line()
    assert ('3 blocks, unknown late, unknown watchdog trip(s), unknown block(s) at the safe '
            'command, 0 lost block(s)') in line
    assert 'no status' in line
    assert not health.fell_back  # unknown is not judged a fallback; lost blocks still are
    assert judge(None, stream(0, 64)).fell_back
    # a driver's own status without a block count says nothing of trips either
    driver = judge({'frames_dropped': 2}, stream(0, 32))
    assert driver.watchdog_trips is None and driver.other == {'frames_dropped': 2}
    assert driver.as_dict()['watchdog_trips'] is None


def test_the_benchs_other_non_zero_counters_are_listed():
    health = judge({'blocks': 100, 'commands_ignored': 7, 'commands_clipped': 0,
                    'model_refusals': 1}, stream(0))
    assert health.other == {'commands_ignored': 7, 'model_refusals': 1}
    assert health.line().endswith('; 7 commands_ignored, 1 model_refusals')


def test_blocks_the_benchs_source_lost_count_as_lost_without_counting_twice():
    # a paced driver that failed to deliver 2 blocks; the runner saw the same 2 as a gap
    health = judge({'blocks': 100, 'lost_blocks': 2}, stream(0, 96))
    assert health.lost == 2 and health.fell_back and 'lost_blocks' not in health.other
    assert judge({'blocks': 100, 'lost_blocks': 3}, stream(0, 32)).lost == 3


class Graph:
    """A stand-in for the runner's monitor node: one /diagnostics subscription, the bench seen."""

    def __init__(self):
        from types import SimpleNamespace

        self.deliver = None
        self.writers = [SimpleNamespace(node_namespace='/extA', node_name='bench')]

    def create_subscription(self, msg_type, topic, callback, qos):
        assert topic == '/diagnostics'
        self.deliver = callback

    def get_publishers_info_by_topic(self, topic):
        return self.writers

    def report(self, name, **counts):
        from diagnostic_msgs.msg import DiagnosticArray
        from diagnostic_msgs.msg import DiagnosticStatus

        self.deliver(DiagnosticArray(status=[DiagnosticStatus(name=name, values=values(**counts))]))


def test_the_runner_reads_the_benchs_own_report_and_waits_for_a_fresh_one():
    from de_bringup.graph.ending import BenchStatus

    graph = Graph()
    status = BenchStatus(graph, '/extA/bench')
    assert status.published
    graph.report('/extA/pi_controller', blocks=7)  # another node's report: not the bench's
    graph.report('/extA/bench')  # the bench before its start counts nothing
    assert status.latest is None and status.received == 1
    graph.report('/extA/bench', blocks=320, watchdog_trips=1, temperature='41.5')
    assert status.latest == {'blocks': 320, 'watchdog_trips': 1}
    # nothing is latched: the first report after the call is a fresh one, and it is waited for
    spins = []
    assert status.wait_fresh(lambda: spins.append(1) or (
        len(spins) == 3 and graph.report('/extA/bench', blocks=352)), timeout=5.0)
    assert len(spins) == 3 and status.latest['blocks'] == 352
    assert not status.wait_fresh(lambda: None, timeout=0.05)  # none came
    # a runner that joins late: its first report is already fresh, no second is needed
    late = BenchStatus(graph, '/extA/bench')
    assert late.wait_fresh(lambda: graph.report('/extA/bench', blocks=384), timeout=0.5)
    assert late.received == 1 and late.latest == {'blocks': 384}
    graph.writers = []
    assert not status.published  # the bench publishes no /diagnostics: not waited for
