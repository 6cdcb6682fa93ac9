"""
The bench's own safety rules: loads and rates the models take, rated command
limits, 0 V after lockstep timeouts, never a non-finite sample, commands from one node only.

Model tests need no ROS; node tests run the bench on a private context with stand-in nodes.
"""

import math

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_node_common.qos import DATA_QOS
import numpy as np
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import Truth
from de_hw_sim.bench_node import BenchNode
from de_hw_sim.driver import ModelDriver
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.models import non_finite
from de_node_common.publisher_tagged_reader import qualified_node_name
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_hw_sim.tube_bench import TubeHvaBench


# -- the models: what they take --------------------------------------------------------------

def test_the_tube_refuses_a_load_its_model_cannot_take_instead_of_going_nan():
    bench = TubeHvaBench()
    low, high = bench.load_range
    assert low == pytest.approx(-0.196, abs=1e-3) and high == 1.0
    with pytest.raises(BenchModelError, match='load_force must be finite and within'):
        bench.simulate_block(Command(voltage=1000.0), 32, 1e9)  # was NaN in the first block
    # the largest accepted load, 2 kV held for 30 s and released: finite all the way
    for k in range(1920):
        out = bench.simulate_block(Command(voltage=2000.0 if k < 960 else 0.0), 32, high)
        assert not non_finite(out, frozenset({'force'})), k
    assert 0.05 < out.truth.displacement < 0.07  # 62 mm longer under 1 N (module doc)


@pytest.mark.parametrize('sample_rate', [1024.0, 2048.0])
@pytest.mark.parametrize('voltage', [500.0, 1000.0, 2000.0])
def test_the_stack_bench_integrates_stably_at_low_sample_rates(sample_rate, voltage):
    # 1024 and 2048 Hz died with a StackModelError in the first blocks (two RK4 steps of
    # 0.5 / 0.25 ms against a 11.7e3 1/s pole); sub-steps of at most 25 us integrate them
    options = ModelOptions()
    slow = make_bench_model('stack', 'flyback', sample_rate=sample_rate, seed=0, options=options)
    fast = make_bench_model('stack', 'flyback', sample_rate=20000.0, seed=0, options=options)
    for _ in range(round(0.1 * sample_rate / 32)):
        out = slow.simulate_block(Command(voltage=voltage), 32, 0.0)
    for _ in range(100):
        ref = fast.simulate_block(Command(voltage=voltage), 20, 0.0)
    assert abs(out.truth.voltage_p - voltage) <= 35.0  # the converter's 30 V hysteresis
    assert out.truth.strain == pytest.approx(ref.truth.strain, abs=3e-4)
    assert slow.substeps == math.ceil(1.0 / sample_rate / 25e-6 - 1e-9)


def test_the_stack_sub_step_rule_leaves_20_khz_bit_identical():
    # max_step large enough never to ask for more steps: the stream of the rule before it
    samples = []
    for config in (StackFlybackBenchConfig(), StackFlybackBenchConfig(max_step=1.0)):
        bench = StackFlybackBench(config)
        assert bench.substeps == 2
        samples.append(np.concatenate([bench.simulate_block(Command(voltage=2000.0), 20,
                                                            -2.0).voltage for _ in range(50)]))
    assert np.array_equal(samples[0], samples[1])  # exact: the same steps, the same code


def test_the_free_stack_refuses_a_load_beyond_its_strain_range():
    bench = StackFlybackBench()
    assert bench.load_range == (-1000.0, 50.0)
    with pytest.raises(BenchModelError, match='load_force must be finite and within'):
        bench.simulate_block(Command(voltage=1000.0), 20, -1e9)
    held = StackFlybackBench(StackFlybackBenchConfig(mechanics='blocked'))
    assert held.load_range == (-math.inf, math.inf)  # the drive holds the strain


def test_ratings_are_the_hardware_and_can_only_be_lowered():
    tube = make_bench_model('tube', 'hva', sample_rate=1024.0, seed=0, options=ModelOptions())
    assert tube.config.rated_voltage == 2100.0  # at the terminal: 2 kV + the 100 V probe
    low = make_bench_model('stack', 'flyback', sample_rate=20000.0, seed=0,
                           options=ModelOptions(rated_voltage=2500.0, rated_energy=0.02))
    assert (low.config.flyback.max_voltage, low.config.flyback.max_energy) == (2500.0, 0.02)
    with pytest.raises(BenchModelError, match='rated_energy must be > 0 and at most'):
        make_bench_model('stack', 'flyback', sample_rate=20000.0, seed=0,
                         options=ModelOptions(rated_energy=1.0))
    with pytest.raises(BenchModelError, match='rated for stack/flyback only'):
        make_bench_model('tube', 'hva', sample_rate=1024.0, seed=0,
                         options=ModelOptions(rated_energy=0.01))


def test_non_finite_names_what_may_not_be_published():
    out = BlockOutput(voltage=np.array([1.0, math.nan]), current=np.zeros(2),
                      truth=Truth(displacement=0.0, strain=0.0, capacitance=1e-9, charge=0.0,
                                  energy=0.0, voltage_p=math.inf))
    assert non_finite(out, frozenset({'force'})) == ['voltage', 'truth.voltage_p']


def test_non_finite_passes_large_finite_samples_and_reads_a_truth_given_as_values():
    # 1e200 squared overflows the quick sum of squares: the samples themselves are finite
    big = BlockOutput(voltage=np.array([1e200, -1e200]), current=np.array([0.0, math.inf]),
                      truth=(0.0, 0.0, math.nan, 1e-9, 0.0, 0.0, 1.0))
    with np.errstate(over='ignore'):
        assert non_finite(big, frozenset({'force'})) == ['current']
        assert non_finite(big) == ['current', 'truth.force']
    truth = big.truth
    assert isinstance(truth, Truth) and big.truth is truth  # built once, on the first read
    assert (truth.strain, truth.capacitance, truth.energy, truth.voltage_p) == (
        0.0, 1e-9, 0.0, 1.0) and math.isnan(truth.force)


def test_a_command_holds_exact_types_whatever_it_was_given():
    command = Command(mode=np.int64(0), voltage=2000, power=True, peak_current=np.float32(4.0))
    assert [type(v) for v in (command.mode, command.voltage, command.power,
                              command.peak_current)] == [int, float, int, float]
    assert (command.mode, command.voltage, command.power, command.peak_current) == (
        0, 2000.0, 1, 4.0)


@pytest.mark.parametrize('name, namespace, expected', [
    ('pi_controller', '/act1', '/act1/pi_controller'),
    ('pi_controller', '/', '/pi_controller'),
    ('/rig/ctl', '/act1', '/rig/ctl'),
    ('sub/ctl', '/act1', '/act1/sub/ctl'),
])
def test_commander_names_resolve_like_node_names(name, namespace, expected):
    assert qualified_node_name(name, namespace) == expected


def test_a_commander_that_is_not_a_node_name_is_refused():
    with pytest.raises(ValueError, match="commander 'a b' is not a node name"):
        qualified_node_name('a b', '/')


# -- the node ----------------------------------------------------------------------------------

class Rig:
    """The bench and a stand-in controller that answers each block (until told to stop)."""

    def __init__(self, graph, namespace, voltage=1000.0, controller='ctl', **params):
        from rclpy.node import Node

        overrides = [Parameter(k, value=v) for k, v in params.items()]
        self.bench = graph.add(BenchNode(context=graph.context, namespace=namespace,
                                         parameter_overrides=overrides))
        self.node = graph.add(Node(controller, context=graph.context, namespace=namespace))
        self.voltage, self.truth = [], []
        self.answer = True
        self.command_voltage = voltage
        self.pub = self.node.create_publisher(ActuatorCommand, 'command', DATA_QOS)
        self.load = self.node.create_publisher(Float64, 'load', DATA_QOS)
        self.node.create_subscription(SampleBlock, 'voltage', self._on_voltage, DATA_QOS)
        self.node.create_subscription(BenchTruth, 'truth', self.truth.append, DATA_QOS)
        self.executor = graph.executor

    def _on_voltage(self, block):
        self.voltage.append(block)
        if self.answer:
            self.pub.publish(ActuatorCommand(last_index=block.first_index + len(block.data) - 1,
                                             voltage=self.command_voltage))

    def block_voltages(self):
        return [set(b.data) for b in self.voltage]


@pytest.mark.parametrize('probe', [0.0, 100.0])
def test_a_command_beyond_the_rating_is_clipped_and_counted(ros_graph, namespace, spin_until,
                                                            probe):
    # a rogue 1e6 V command reached the tube as 5 kV (the HVA's own range); a 2 kV command
    # with the 100 V probe on top put 2.1 kV on a tube rated 2 kV
    rig = Rig(ros_graph, namespace, voltage=1.0e6, transducer='tube', power_stage='hva',
              probe_amplitude=probe, rated_voltage=2000.0, duration=20 * 32 / 1024.0)
    assert spin_until(rig.executor, lambda: rig.bench.finished and len(rig.truth) == 20)
    assert rig.bench._step.command_limit == 2000.0 - probe
    peaks = [max(b.data) for b in rig.voltage]
    # the monitor's LSB and noise; with the probe, the sine's crest reaches the rating
    assert max(peaks) <= 2000.0 + 0.2 and peaks[-1] > 2000.0 - 1.0 - 0.01 * probe
    assert rig.bench.commands_clipped >= 19  # every answer (the last may come after the end)


def test_a_rating_that_leaves_no_room_above_the_probe_is_refused(ros_context, namespace):
    with pytest.raises(BenchModelError, match='leaves no command room above the 100 V probe'):
        BenchNode(context=ros_context, namespace=namespace, parameter_overrides=[
            Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
            Parameter('rated_voltage', value=100.0)])


def test_the_ratings_are_read_only_parameters_that_refuse_more_than_the_hardware(
        ros_context, namespace):
    bench = BenchNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('transducer', value='stack'), Parameter('power_stage', value='flyback'),
        Parameter('sample_rate', value=20000.0)])
    try:
        assert bench.get_parameter('rated_voltage').value == 3000.0
        assert bench.get_parameter('rated_energy').value == pytest.approx(0.027)
        assert bench.describe_parameter('rated_energy').read_only
        result = bench.set_parameters([Parameter('rated_voltage', value=2000.0)])[0]
        assert not result.successful
    finally:
        bench.destroy_node()
    with pytest.raises(InvalidParameterValueException, match='rated_voltage'):
        BenchNode(context=ros_context, namespace=namespace, parameter_overrides=[
            Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
            Parameter('rated_voltage', value=5000.0)])


def test_a_huge_load_is_refused_and_counted_and_every_sample_stays_finite(
        ros_graph, namespace, spin_until):
    # 1e9 N made the tube bench publish NaN current and truth
    rig = Rig(ros_graph, namespace, transducer='tube', power_stage='hva',
              duration=30 * 32 / 1024.0)
    rig.load.publish(Float64(data=1.0e9))
    assert spin_until(rig.executor, lambda: rig.bench.finished and len(rig.truth) == 30)
    assert rig.bench.loads_refused == 1
    assert all(np.all(np.isfinite(b.data)) for b in rig.voltage)
    assert all(math.isfinite(t.displacement) and math.isfinite(t.capacitance)
               and math.isfinite(t.voltage_p) for t in rig.truth)
    assert rig.truth[-1].voltage_p > 900.0  # the command was kept (no fall-back to 0 V)


def test_a_model_that_goes_non_finite_is_never_published(ros_graph, namespace, spin_until):
    rig = Rig(ros_graph, namespace, duration=1.0)

    class Broken:
        sample_rate = 1024.0

        def simulate_block(self, command, n, load):
            return BlockOutput(voltage=np.full(n, math.nan), current=np.zeros(n),
                               truth=Truth())

    rig.bench._driver = ModelDriver(Broken(), rated_voltage=5000.0)
    assert spin_until(rig.executor, lambda: rig.bench.failed, timeout=5.0)
    spin_until(rig.executor, lambda: False, timeout=0.2)
    assert rig.voltage == [] and rig.truth == []


def test_lockstep_commands_zero_volts_after_three_timeouts_in_a_row(
        ros_graph, namespace, spin_until):
    # a SIGKILLed controller left its last (high) command held block after block
    rig = Rig(ros_graph, namespace, voltage=1500.0, block_size=16, lockstep_timeout=0.05)
    assert spin_until(rig.executor, lambda: len(rig.voltage) >= 5)
    rig.answer = False  # the controller dies
    n = len(rig.voltage)
    assert spin_until(rig.executor, lambda: len(rig.voltage) >= n + 5, timeout=5.0)
    after = rig.block_voltages()[n:n + 5]
    # the block its last answer applies to, two timeouts holding 1.5 kV, the third: 0 V
    assert after[:3] == [{1500.0}] * 3 and after[3:] == [{0.0}] * 2, after
    assert rig.bench.safe_stops == 1 and rig.bench.timeouts >= 4
    rig.answer = True  # it comes back: its next command releases the 0 V
    m = len(rig.voltage)
    assert spin_until(rig.executor, lambda: len(rig.voltage) >= m + 3)
    assert rig.block_voltages()[-1] == {1500.0}


def test_commands_from_another_node_are_ignored_and_counted(ros_graph, namespace, spin_until):
    from rclpy.node import Node

    # the rogue is served first, so without the rule its answers win every block's race
    rogue = ros_graph.add(Node('rogue', context=ros_graph.context, namespace=namespace))
    pub = rogue.create_publisher(ActuatorCommand, 'command', DATA_QOS)

    def on_block(block):  # answers every block, with 0 V and 2 kV in turn
        pub.publish(ActuatorCommand(last_index=block.first_index + 15,
                                    voltage=2000.0 * (block.first_index // 16 % 2)))

    rogue.create_subscription(SampleBlock, 'voltage', on_block, DATA_QOS)
    rig = Rig(ros_graph, namespace, voltage=1000.0, block_size=16, duration=40 * 16 / 1024.0,
              commander='ctl')
    assert spin_until(rig.executor, lambda: rig.bench.finished and len(rig.voltage) == 40)
    spin_until(rig.executor, lambda: False, timeout=0.2)
    assert rig.block_voltages()[1:] == [{1000.0}] * 39
    assert rig.bench.commands_ignored >= 39 and rig.bench.duplicate_answers == 0
    assert rig.bench.timeouts == 0


def test_without_publisher_identity_the_bench_still_runs(
        ros_graph, namespace, spin_until, monkeypatch):
    import de_hw_sim.bench_node as bench_node

    def unavailable(*args, **kwargs):
        raise OSError('not here')

    monkeypatch.setattr(bench_node, 'PublisherTaggedReader', unavailable)
    rig = Rig(ros_graph, namespace, voltage=700.0, block_size=16, duration=10 * 16 / 1024.0)
    assert rig.bench._reader is None
    assert spin_until(rig.executor, lambda: rig.bench.finished and len(rig.voltage) == 10)
    assert rig.block_voltages()[1:] == [{700.0}] * 9
