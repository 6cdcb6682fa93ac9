"""The driver kit: a lab's driver behind the bench node, with the node's safety rules."""

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_node import BenchNode
from de_hw_sim.driver import make_driver
from de_hw_sim.driver_template import LoopbackDriver

TEMPLATE = 'de_hw_sim.driver_template:LoopbackDriver'


def test_the_template_charges_its_capacitor_as_a_first_order_rc_would():
    # its own numbers, not one of the bench models: 2 nF through 50 kohm, amplifier lag 0.2 ms
    driver = LoopbackDriver(sample_rate=1.0e6, block_size=1000)
    driver.open()
    driver.write(Command(voltage=500.0))
    blocks = [driver.read_block(1000) for _ in range(20)]  # 20 ms: 100 amplifier lags
    v = np.concatenate([b.voltage for b in blocks])
    i = np.concatenate([b.current for b in blocks])
    assert v[0] == 0.0 and v[-1] == pytest.approx(500.0, rel=1e-9)
    # the charge that flowed is C times the final voltage (rectangle rule over 1 us samples:
    # about dt / 2RC = 0.5 % too much)
    assert np.sum(i) * 1e-6 == pytest.approx(2.0e-9 * 500.0, rel=0.01)
    assert blocks[-1].truth.charge == pytest.approx(1.0e-6, rel=1e-6)
    assert math.isnan(blocks[-1].truth.displacement)
    driver.safe()
    assert driver.read_block(5000).voltage[-1] == pytest.approx(0.0, abs=1e-6)  # 25 lags


@pytest.mark.parametrize('spec, options, message', [
    ('no_colon', {}, 'package.module:Class'),
    ('de_hw_sim.no_such_module:X', {}, 'importing de_hw_sim.no_such_module failed'),
    ('de_hw_sim.driver_template:Nope', {}, 'no class Nope'),
    ('/nonexistent/driver.py:X', {}, 'no file'),
    (TEMPLATE, {'rated_voltage': -5.0}, 'rated_voltage must be'),
    (TEMPLATE, {'no_such_option': 1}, 'unexpected keyword'),
])
def test_a_driver_that_cannot_be_used_is_refused_in_one_line(spec, options, message):
    with pytest.raises(BenchModelError, match=message):
        make_driver(spec, sample_rate=1000.0, block_size=10, options=options)


def test_a_driver_from_a_file_is_loaded(tmp_path):
    source = tmp_path / 'my_driver.py'
    source.write_text('from de_hw_sim.driver_template import LoopbackDriver\n'
                      'class MyDriver(LoopbackDriver):\n    transducer = "mine"\n')
    driver = make_driver(f'{source}:MyDriver', sample_rate=1000.0, block_size=10, options={})
    assert driver.transducer == 'mine'


class Probe:
    """A stand-in controller: answers every voltage block with one voltage command."""

    def __init__(self, context, namespace, voltage):
        from de_interfaces.msg import ActuatorCommand
        from de_interfaces.msg import SampleBlock
        from de_node_common.qos import DATA_QOS
        from rclpy.node import Node

        self.node = Node('probe', context=context, namespace=namespace)
        self.voltage, self.current, self.answer = [], [], True
        pub = self.node.create_publisher(ActuatorCommand, 'command', DATA_QOS)

        def on_voltage(block):
            self.voltage.append(block)
            if self.answer:
                pub.publish(ActuatorCommand(last_index=block.first_index + len(block.data) - 1,
                                            voltage=voltage))

        self.node.create_subscription(SampleBlock, 'voltage', on_voltage, DATA_QOS)
        self.node.create_subscription(SampleBlock, 'current', self.current.append, DATA_QOS)


def make_bench(context, namespace, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return BenchNode(context=context, namespace=namespace, parameter_overrides=overrides)


@pytest.mark.ros
def test_a_paced_driver_cannot_run_in_lockstep(ros_context, namespace):
    with pytest.raises(BenchModelError, match='real time only'):
        make_bench(ros_context, namespace, driver=TEMPLATE, driver_options='paced=true')


@pytest.mark.ros
def test_bad_driver_options_are_refused(ros_context, namespace):
    with pytest.raises(BenchModelError, match='not name=value'):
        make_bench(ros_context, namespace, driver=TEMPLATE, driver_options='[1, 2]')


def test_driver_options_are_read_as_name_value_pairs_or_json():
    from de_hw_sim.driver import driver_options

    assert driver_options('paced=true, rated_voltage=800.0,name=abc') == {
        'paced': True, 'rated_voltage': 800.0, 'name': 'abc'}
    assert driver_options('{"paced": false}') == {'paced': False}
    assert driver_options('') == {}
    with pytest.raises(BenchModelError, match='JSON object'):
        driver_options('{"paced": ')


@pytest.mark.ros
@pytest.mark.parametrize('paced', [False, True])
def test_the_bench_runs_a_drivers_blocks_and_keeps_its_rules(
        ros_context, ros_graph, namespace, spin_until, paced):
    # unpaced in lockstep (a model), paced in real time (the driver's blocking read is the clock):
    # the blocks reach the topics by the contract, commands beyond the driver's rating are
    # clipped, and a silent controller gets the safe output from the node's watchdog
    params = {'driver': TEMPLATE, 'sample_rate': 10_000.0, 'block_size': 100,
              'driver_options': f'rated_voltage=800.0,paced={str(paced).lower()}'}
    if paced:
        params['lockstep'] = False
    bench = make_bench(ros_context, namespace, **params)
    assert bench.get_parameter('rated_voltage').value == 800.0
    probe = Probe(ros_context, namespace, voltage=1000.0)
    for node in (bench, probe.node):
        ros_graph.add(node)
    executor = ros_graph.executor
    assert spin_until(executor, lambda: len(probe.current) >= 30, timeout=20.0)
    firsts = [b.first_index for b in probe.voltage[:30]]
    assert firsts == list(range(0, 3000, 100))
    assert [b.first_index for b in probe.current[:30]] == firsts
    assert max(max(b.data) for b in probe.voltage) <= 800.0 + 1e-9
    assert probe.voltage[25].data[-1] == pytest.approx(800.0, rel=1e-6)  # clipped, held
    assert bench.commands_clipped > 0
    if paced:
        probe.answer = False
        silent_from, trips = len(probe.voltage), bench.watchdog_trips
        assert spin_until(executor, lambda: len(probe.voltage) >= silent_from + 8, timeout=10.0)
        # one trip for the silence (none if a trip of a loaded host's late command still
        # held when it began); 10 ms blocks on a busy host may trip before it too
        assert bench.watchdog_trips - trips <= 1 and bench.watchdog_trips >= 1
        # the trip comes 1.5 blocks into the silence and applies from the next block the driver
        # reads (one is in the read already): 0 V from the fourth block on
        after = [b.data[-1] for b in probe.voltage[silent_from:silent_from + 8]]
        assert max(abs(v) for v in after[4:]) < 1.0, after


@pytest.mark.ros
def test_a_drivers_probe_is_left_room_below_its_rating(
        ros_context, ros_graph, namespace, spin_until, tmp_path):
    # a driver that adds its own 50 V probe on top: the bench clips commands at 800 - 50 V so
    # the crest stays within the 800 V the driver is rated for at its terminal
    source = tmp_path / 'probing_driver.py'
    source.write_text('from de_hw_sim.driver_template import LoopbackDriver\n'
                      'class ProbingDriver(LoopbackDriver):\n    probe_amplitude = 50.0\n')
    bench = make_bench(ros_context, namespace, driver=f'{source}:ProbingDriver',
                       sample_rate=10_000.0, block_size=100,
                       driver_options='rated_voltage=800.0')
    assert bench._step.command_limit == 750.0
    probe = Probe(ros_context, namespace, voltage=1000.0)
    for node in (bench, probe.node):
        ros_graph.add(node)
    assert spin_until(ros_graph.executor, lambda: len(probe.voltage) >= 30, timeout=20.0)
    assert probe.voltage[25].data[-1] == pytest.approx(750.0, rel=1e-6)
    assert bench.commands_clipped > 0
