"""The bench node on the real middleware: lockstep handshake, /clock, timeouts, real time."""

import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_node_common.qos import DATA_QOS
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_node import BenchNode

pytestmark = pytest.mark.ros


class Probe:
    """A stand-in controller: records what the bench publishes and answers on demand."""

    def __init__(self, context, namespace, answer=True, voltage=50.0):
        from rclpy.node import Node

        self.node = Node('probe', context=context, namespace=namespace)
        self.voltage, self.current, self.truth, self.clock = [], [], [], []
        self.answer = answer
        self.command_voltage = voltage
        self.pub = self.node.create_publisher(ActuatorCommand, 'command', DATA_QOS)
        self.node.create_subscription(SampleBlock, 'voltage', self._on_voltage, DATA_QOS)
        self.node.create_subscription(SampleBlock, 'current', self.current.append, DATA_QOS)
        self.node.create_subscription(BenchTruth, 'truth', self.truth.append, DATA_QOS)
        self.node.create_subscription(Clock, '/clock', self.clock.append, DATA_QOS)

    def _on_voltage(self, block):
        self.voltage.append(block)
        if self.answer:
            self.pub.publish(ActuatorCommand(
                last_index=block.first_index + len(block.data) - 1, voltage=self.command_voltage))


def make_bench(context, namespace, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return BenchNode(context=context, namespace=namespace, parameter_overrides=overrides)


def test_lockstep_publishes_every_block_once_with_its_clock(
        ros_context, ros_graph, namespace, spin_until):
    bench = make_bench(ros_context, namespace, block_size=16, duration=0.5, rc_capacitance=1e-7,
                       rc_resistance=1e7)
    probe = Probe(ros_context, namespace)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: bench.finished and len(probe.current) == 32)
    spin_until(executor, lambda: False, timeout=0.2)  # nothing more may come
    assert [b.first_index for b in probe.voltage] == list(range(0, 512, 16))
    assert [b.first_index for b in probe.current] == list(range(0, 512, 16))
    assert [t.last_index for t in probe.truth] == list(range(15, 512, 16))
    # /clock once per block, at the end of the block's interval
    assert len(probe.clock) == 32
    assert probe.clock[0].clock.nanosec == round(16 / 1024 * 1e9)
    assert probe.clock[-1].clock.sec == 0 and probe.clock[-1].clock.nanosec == 500_000_000
    # block 0 ran under the initial 0 V, block 1 on under the probe's 50 V
    assert set(probe.voltage[0].data) == {0.0} and set(probe.voltage[1].data) == {50.0}
    assert bench.timeouts == 0


def test_lockstep_waits_for_the_command_then_times_out_and_holds(
        ros_context, ros_graph, namespace, spin_until):
    bench = make_bench(ros_context, namespace, block_size=32, lockstep_timeout=0.3)
    probe = Probe(ros_context, namespace, answer=False)
    probe.pub  # a command publisher exists, so the bench starts
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: len(probe.voltage) == 1)
    t0 = time.monotonic()
    assert spin_until(executor, lambda: len(probe.voltage) == 2, timeout=5.0)
    waited = time.monotonic() - t0
    assert waited >= 0.25  # it did wait for the answering command
    assert bench.timeouts == 1
    assert set(probe.voltage[1].data) == {0.0}  # the last (initial) command held


def test_real_time_mode_paces_to_wall_clock_without_clock_topic(
        ros_context, ros_graph, namespace, spin_until):
    bench = make_bench(ros_context, namespace, block_size=32, lockstep=False)
    probe = Probe(ros_context, namespace)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: len(probe.voltage) >= 1)
    t0 = time.monotonic()
    n0 = len(probe.voltage)
    spin_until(executor, lambda: False, timeout=1.0)
    blocks_per_s = (len(probe.voltage) - n0) / (time.monotonic() - t0)
    assert 20 <= blocks_per_s <= 44  # 32 blocks/s nominal
    assert probe.clock == []
    indices = [b.first_index for b in probe.voltage]
    assert indices == list(range(0, 32 * len(indices), 32))


def test_unknown_model_pair_is_refused(ros_context, namespace):
    with pytest.raises(BenchModelError, match='tube/flyback is not simulated'):
        make_bench(ros_context, namespace, transducer='tube', power_stage='flyback')


def test_out_of_range_block_size_is_refused(ros_context, namespace):
    with pytest.raises(InvalidParameterValueException, match='block_size'):
        make_bench(ros_context, namespace, block_size=0)


@pytest.mark.parametrize('transducer, power_stage, sample_rate, block_size, voltage', [
    ('tube', 'hva', 1024.0, 32, 1000.0),
    ('stack', 'flyback', 20000.0, 20, 1500.0),
])
def test_paper_benches_run_in_lockstep(ros_context, ros_graph, namespace, spin_until, transducer,
                                       power_stage, sample_rate, block_size, voltage):
    bench = make_bench(ros_context, namespace, transducer=transducer, power_stage=power_stage,
                       sample_rate=sample_rate, block_size=block_size,
                       duration=40 * block_size / sample_rate)
    probe = Probe(ros_context, namespace, voltage=voltage)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: bench.finished and len(probe.truth) == 40)
    assert [b.first_index for b in probe.current] == list(range(0, 40 * block_size,
                                                                block_size))
    last = probe.truth[-1]
    assert 0.0 < last.capacitance < 1e-7 and last.voltage_p > 0.0
    if transducer == 'tube':
        # the probing sine rides on the commanded voltage
        v = probe.voltage[-1].data
        assert max(v) - min(v) == pytest.approx(200.0, rel=0.05)
    else:
        assert last.energy > 0.0 and last.strain > 0.0  # charged, compressed


def test_stack_mechanics_parameters_reach_the_model(ros_context, ros_graph, namespace, spin_until):
    # position drive: at rest at 0.5 % strain, stepped to 1 % at 1 ms; the load topic ignored
    bench = make_bench(ros_context, namespace, transducer='stack', power_stage='flyback',
                       sample_rate=20000.0, block_size=20, duration=0.01,
                       mechanics='position', drive_step_times=[0.0, 0.001],
                       drive_step_strains=[0.005, 0.01], drive_time_constant=0.5e-3)
    probe = Probe(ros_context, namespace, voltage=2500.0)
    load = probe.node.create_publisher(Float64, 'load', DATA_QOS)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    load.publish(Float64(data=-3.0))
    assert spin_until(executor, lambda: bench.finished and len(probe.truth) == 10)
    strains = [t.strain for t in probe.truth]
    assert strains[0] == pytest.approx(0.005, abs=2e-4)  # laser noise 0.5 um = 5e-5
    assert strains[-1] == pytest.approx(0.01, abs=2e-4)
    # the load cell reads the holding force (2U/V - sigma_elast) A, stack Eq. (3), (4), (21):
    # 2.43 N at 19 mJ and 1 %, less the Maxwell spring still stretched from the step
    last = probe.truth[-1]
    static = (2.0 * last.energy / 1.4e-6 - 1.08e6 / 3 * (1 / 0.99 - 0.99 ** 2)) * (
        1.4e-6 / 9.6e-3 / 0.99)
    assert static - 0.15 < last.force < static + 0.02


def test_mechanics_other_than_free_is_refused_for_the_tube(ros_context, namespace):
    with pytest.raises(BenchModelError, match='simulated for stack/flyback only'):
        make_bench(ros_context, namespace, transducer='tube', power_stage='hva',
                   mechanics='blocked')


def test_real_time_bench_goes_quiet_after_its_run(ros_context, ros_graph, namespace, spin_until):
    """After "run complete" in real time: no watchdog trips and no lateness, nothing driven."""
    bench = make_bench(ros_context, namespace, block_size=32, lockstep=False, duration=0.25)
    probe = Probe(ros_context, namespace, voltage=100.0)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: bench.finished, timeout=10.0)
    trips = bench.watchdog_trips
    end = time.monotonic() + 0.5  # ten block periods with no command coming
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
    assert bench.watchdog_trips == trips


def test_power_commands_to_the_tube_are_refused_and_said_once_a_second(
        ros_context, ros_graph, namespace, spin_until, capfd):
    # was: one unthrottled ERROR per block; now counted, said at most once a second
    bench = make_bench(ros_context, namespace, transducer='tube', power_stage='hva',
                       duration=2.0)
    probe = Probe(ros_context, namespace, answer=False)
    ros_graph.add(bench)
    ros_graph.add(probe.node)

    def answer_with_power(block):
        probe.pub.publish(ActuatorCommand(
            last_index=block.first_index + len(block.data) - 1, mode=ActuatorCommand.POWER,
            power=1, peak_current=4.0))

    probe.node.create_subscription(SampleBlock, 'voltage', answer_with_power, DATA_QOS)
    t0 = time.monotonic()
    assert spin_until(ros_graph.executor, lambda: bench.finished, timeout=30.0)
    wall = time.monotonic() - t0
    assert bench.model_refusals == 63  # every block after the first, 64 blocks in 2 s
    said = [line for line in capfd.readouterr().err.splitlines()
            if 'the model refused the command or load' in line]
    assert 1 <= len(said) <= wall + 1.0, (wall, said)  # at most one per wall second
    assert all(line.endswith('block(s) so far)') for line in said)


class Reports:
    """The bench's reports on /diagnostics, as a monitor reads them: (level, message, counters)."""

    def __init__(self, node, bench):
        from diagnostic_msgs.msg import DiagnosticArray

        from de_node_common.qos import DIAGNOSTICS_QOS

        self.seen = []
        node.create_subscription(DiagnosticArray, '/diagnostics', lambda array: self.seen.extend(
            (s.level, s.message, {v.key: int(v.value) for v in s.values})
            for s in array.status if s.name == bench), DIAGNOSTICS_QOS)

    def last(self, name):
        return self.seen[-1][2].get(name, 0) if self.seen else 0


def answered_real_time_bench(ros_context, ros_graph, namespace, spin_until):
    """A real-time bench answered at 100 V for 5 blocks: (bench, probe, its reports)."""
    bench = make_bench(ros_context, namespace, block_size=32, lockstep=False)
    probe = Probe(ros_context, namespace, voltage=100.0)
    reports = Reports(probe.node, f'{namespace}/bench')
    for node in (bench, probe.node):
        ros_graph.add(node)
    assert spin_until(ros_graph.executor, lambda: len(probe.voltage) >= 5)
    return bench, probe, reports


def test_real_time_health_is_published_on_diagnostics(ros_context, ros_graph, namespace,
                                                      spin_until):
    # the bench's fall-backs reach a runner or monitor over /diagnostics: blocks, late blocks,
    # watchdog trips and the blocks run at the safe command, under the bench's full name
    from de_node_common.status import ERROR

    _, probe, reports = answered_real_time_bench(ros_context, ros_graph, namespace, spin_until)
    probe.answer = False  # the controller falls silent: the watchdog commands 0 V
    assert spin_until(ros_graph.executor, lambda: reports.last('safe_blocks') >= 3,
                      timeout=10.0)
    level, message, counts = reports.seen[-1]
    assert counts['watchdog_trips'] == 1 and counts['blocks'] >= counts['safe_blocks'] + 5
    assert ERROR in {lvl for lvl, _, _ in reports.seen}
    assert any('watchdog_trips rose to 1' in msg for _, msg, _ in reports.seen), reports.seen
    assert probe.voltage[-1].data[-1] == pytest.approx(0.0, abs=1e-9)


def test_a_clean_stop_is_no_fallback_on_diagnostics(ros_context, ros_graph, namespace,
                                                    spin_until):
    # the controller stops cleanly (the safe command, nothing after it): the watchdog's 0 V
    # after it is the stop asked for, reported OK as stopped blocks, not ERROR safe blocks
    from de_node_common.safe_output import safe_command
    from de_node_common.status import ERROR

    bench, probe, reports = answered_real_time_bench(ros_context, ros_graph, namespace,
                                                     spin_until)
    probe.answer = False
    before = bench.health()  # (a trip before the stop, on a loaded host, stays counted)
    probe.pub.publish(safe_command())
    assert spin_until(ros_graph.executor, lambda: reports.last('stopped_blocks') >= 40,
                      timeout=10.0)
    assert bench._loop.counts()['watchdog_trips'] > before['watchdog_trips']  # it did trip
    after = [r for r in reports.seen if r[2].get('stopped_blocks')]
    assert all(level != ERROR for level, _, _ in after), after
    for name in ('watchdog_trips', 'safe_blocks'):
        assert after[-1][2][name] == before[name], (name, after[-1], before)
    assert probe.voltage[-1].data[-1] == pytest.approx(0.0, abs=1e-9)


def test_a_block_too_long_to_control_is_warned_of(ros_context, namespace, capfd):
    # was: block_size 1e6 (977 s a block at 1024 Hz) accepted without a word
    make_bench(ros_context, namespace, block_size=1_000_000)
    assert 'one block every 976.562 s' in capfd.readouterr().err
    make_bench(ros_context, namespace + 'b', block_size=32)
    assert 'corrects that seldom' not in capfd.readouterr().err


def test_an_unknown_scheduling_is_refused_naming_the_choices(ros_context, namespace):
    from de_node_common.params import NodeParameterError

    with pytest.raises(NodeParameterError, match='scheduling must be one of fifo, nice, none'):
        make_bench(ros_context, namespace, scheduling='fastest')
