"""
The ``bench`` node: a simulated DE transducer, its power stage and its sensors on topics.

Per block it publishes ``/clock`` (lockstep only), ``truth``, ``voltage`` and ``current``;
it applies the newest ``command`` over the next block (zero-order hold) and the newest
``load`` force. The lockstep rule and the sampling convention are in ``lockstep.py`` and
``bench_model.py``; the model is chosen by the ``transducer`` and ``power_stage`` parameters.

The stack's ``mechanics`` parameter chooses how the test rig holds it (Section 5.1, Fig. 5):
``free`` (default; the ``load`` force acts), ``blocked`` (the strain held at
``blocked_strain``: Fig. 8 and 13) or ``position`` (the position-controlled drive steps the
strain through ``drive_step_strains`` at ``drive_step_times``: Fig. 14). The drive's steps are
bench parameters, not a topic: ``load`` carries a force by contract (DESIGN.md), and a
step list timed by the bench's own sample clock keeps a run repeatable. In the held modes the
``load`` topic is ignored and ``truth.force`` is the load cell's reaction.

Watchdog (real-time mode): when no command has arrived for ``command_timeout`` seconds of wall
time (0: 1.5 block periods), the bench commands 0 V itself (mode VOLTAGE: the HVA slews to
0 V within its current limit, 2 kV in ~1.2 ms; the flyback's voltage control discharges C_p),
says so once, and takes the next command that arrives. A dead estimator or controller thus
leaves the actuator discharged within two blocks, as a high-voltage supply that loses its
controller should. In lockstep the bench instead waits ``lockstep_timeout``, says so and holds
the last command (DESIGN.md): there the controller's own watchdog commands 0 V.

Over-voltage protection (stack/flyback, :mod:`de_hw_sim.flyback`): when the field energy or
``v_p`` passes the converter's cut-off (27 mJ, 3 kV), e.g. as a released stack relaxes, the
power stage discharges whatever the command. The bench logs it (a warning, at most once a
second, with the number of trips so far, also in the run-complete line) and counts it in
``protection_events``; the ``truth`` message is unchanged (DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from de_hw_sim.bench_model import BenchModel
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import MODE_VOLTAGE
from de_hw_sim.lockstep import BlockClock
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.lockstep import LockstepError
from de_hw_sim.node_main import run_node
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.tube import TubeConfig

# Topic names (relative, so a namespace moves the whole rig) and their QoS.
VOLTAGE_TOPIC = 'voltage'
CURRENT_TOPIC = 'current'
TRUTH_TOPIC = 'truth'
COMMAND_TOPIC = 'command'
LOAD_TOPIC = 'load'
CLOCK_TOPIC = '/clock'
DATA_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _float_param(
    description: str, low: float, high: float, *, read_only: bool = True
) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=description,
        read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high)],
    )


def _int_param(description: str, low: int, high: int) -> ParameterDescriptor:
    return ParameterDescriptor(
        description=description,
        read_only=True,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=1)],
    )


def stamp_of(index: int, sample_rate: float, offset_ns: int = 0) -> Time:
    """Time of stream index ``index`` as a ROS stamp (integer nanoseconds)."""
    ns = offset_ns + round(index * 1e9 / sample_rate)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class BlockTiming:
    """
    Optional diagnostic of a bench (off unless a caller sets ``BenchNode.timing``): wall times.

    All times are ``time.monotonic()``, s, keyed by a block's ``last_index``: ``started`` when
    the bench began simulating the block, ``published`` just before its ``truth``,
    ``voltage`` and ``current`` went out, ``answered`` when the first ``command`` with that
    ``last_index`` arrived. In-process readers (the benchmark, tests) take the loop latency
    (``answered - published``) and the deadline (the next block's ``started``) from it. It
    records only; the bench behaves the same with it on or off.
    """

    def __init__(self) -> None:
        self.started: dict[int, float] = {}
        self.published: dict[int, float] = {}
        self.answered: dict[int, float] = {}


class BenchNode(Node):
    """Simulated bench: transducer, power stage and sensors, in lockstep or real time."""

    def __init__(self, **kwargs) -> None:
        super().__init__('bench', **kwargs)
        self._declare_parameters()
        p = self._read_parameters()
        try:
            self._clock_cfg = BlockClockConfig(
                sample_rate=p['sample_rate'], block_size=p['block_size'], duration=p['duration']
            )
            self._model = self._make_model(p)
        except (LockstepError, BenchModelError) as err:
            self.get_logger().fatal(f'bad parameters: {err}')
            raise
        self._blocks = BlockClock(self._clock_cfg)
        self._lockstep = p['lockstep']
        self._timeout = p['lockstep_timeout']
        self._command_timeout = p['command_timeout'] or 1.5 * self._clock_cfg.block_period
        self._last_command_at = 0.0  # monotonic time of the last command, s
        self._safe = False  # the watchdog's 0 V is in force
        self.watchdog_trips = 0
        self.protection_events = 0  # over-voltage protection trips of the power stage
        self._hold_start = p['hold_start']
        self._command = Command()
        self._load_force = 0.0
        self._started = False
        self._waiting_since = 0.0
        self._wall_start = 0.0
        self._offset_ns = 0
        self.timeouts = 0
        self.timing: BlockTiming | None = None  # diagnostic, see BlockTiming

        self._pub_voltage = self.create_publisher(SampleBlock, VOLTAGE_TOPIC, DATA_QOS)
        self._pub_current = self.create_publisher(SampleBlock, CURRENT_TOPIC, DATA_QOS)
        self._pub_truth = self.create_publisher(BenchTruth, TRUTH_TOPIC, DATA_QOS)
        self._pub_clock = self.create_publisher(ClockMsg, CLOCK_TOPIC, DATA_QOS)
        self._sub_command = self.create_subscription(
            ActuatorCommand, COMMAND_TOPIC, self._on_command, DATA_QOS
        )
        self.create_subscription(Float64, LOAD_TOPIC, self._on_load, DATA_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self._poll = self.create_timer(0.02, self._on_poll, clock=steady)
        self._rt_timer = None
        self.get_logger().info(
            f'bench {p["transducer"]}/{p["power_stage"]} ({p["mechanics"]}): '
            f'{self._clock_cfg.sample_rate:g} Hz, '
            f'{self._clock_cfg.block_size} samples per block, '
            f'{"lockstep" if self._lockstep else "real time"}, '
            f'duration {self._clock_cfg.duration:g} s (0: no end)'
        )

    # -- parameters --------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = self.declare_parameter
        d('transducer', 'rc', ParameterDescriptor(
            description='transducer model: rc (series-RC reference load), tube, stack',
            read_only=True))
        d('power_stage', 'ideal', ParameterDescriptor(
            description='power stage: ideal (voltage source, with rc), hva (with tube), '
                        'flyback (with stack)', read_only=True))
        d('sample_rate', 1024.0, _float_param('sample rate, Hz', 1.0, 1.0e7))
        d('block_size', 32, _int_param('samples per block (>= 1)', 1, 1_000_000))
        d('duration', 0.0, _float_param('sim time to run, s (0: no end)', 0.0, 1.0e9))
        d('lockstep', True, ParameterDescriptor(
            description='true: wait for the answering command each block and publish /clock; '
                        'false: pace to wall-clock time and use the latest command',
            read_only=True))
        d('lockstep_timeout', 1.0, _float_param(
            'wall time to wait for the answering command before holding the last one, s',
            0.001, 3600.0, read_only=False))
        d('command_timeout', 0.0, _float_param(
            'real time: wall time without a command after which the bench commands 0 V, s '
            '(0: 1.5 block periods)', 0.0, 3600.0))
        d('hold_start', False, ParameterDescriptor(
            description='true: do not start until this is set to false (a runner sets it once '
                        'its recorder is connected); false: start once a command publisher is '
                        'present'))
        d('seed', 0, _int_param('seed of the measurement noise', 0, 2**31 - 1))
        d('rc_resistance', 1.0e6, _float_param('RC load: series resistance R, ohm', 1e-3, 1e15))
        d('rc_capacitance', 1.0e-9, _float_param('RC load: capacitance C, F', 1e-18, 1e3))
        d('probe_frequency', 32.0, _float_param('tube/hva: probing sine frequency, Hz',
                                                0.0, 1.0e6))
        d('probe_amplitude', 100.0, _float_param('tube/hva: probing sine amplitude, V (0: off)',
                                                 0.0, 1.0e4))
        d('initial_voltage', 0.0, _float_param('stack/flyback: voltage across C_p at t = 0, V',
                                               0.0, 1.0e4))
        d('current_sampling', 'instantaneous', ParameterDescriptor(
            description='tube/hva current monitor: instantaneous (sampled at the sample '
                        'instants, the paper\'s dSPACE) or mean (each sample the mean over its '
                        'interval: charge-conserving, for charge-integrating estimators)',
            read_only=True))
        d('mechanics', 'free', ParameterDescriptor(
            description='stack/flyback: free (the load force acts), blocked (strain held at '
                        'blocked_strain; truth.force = the holding force) or position (the '
                        'drive steps the strain; load ignored)', read_only=True))
        d('blocked_strain', 0.0, _float_param(
            'stack/flyback, mechanics blocked: compression strain held, 1', -0.4, 0.8))
        d('drive_step_times', [0.0], ParameterDescriptor(
            description='stack/flyback, mechanics position: times of the drive strain steps, '
                        's (increasing, the first 0: the initial strain)', read_only=True))
        d('drive_step_strains', [0.0], ParameterDescriptor(
            description='stack/flyback, mechanics position: compression strain reference from '
                        'each step time on, 1', read_only=True))
        d('drive_time_constant', 1.0e-3, _float_param(
            'stack/flyback, held mechanics: time constant of the drive\'s critically damped '
            'response, s', 1.0e-6, 10.0))
        # The tube's viscoelastic parameters (de_hw_sim.tube; de_identify fits them to Table II).
        d('tube_set_modulus', TubeConfig.set_modulus, _float_param(
            'tube/hva: modulus of the set network mu_set, Pa', 1.0e2, 1.0e7))
        d('tube_creep_modulus', TubeConfig.creep_modulus, _float_param(
            'tube/hva: modulus of the axial creep branch k_c, Pa', 1.0e2, 1.0e7))
        d('tube_axial_viscosity', TubeConfig.axial_viscosity, _float_param(
            'tube/hva: axial dashpot eta_1, Pa s', 1.0e2, 1.0e8))
        d('tube_hoop_viscosity', TubeConfig.hoop_viscosity, _float_param(
            'tube/hva: hoop dashpot eta_2, Pa s', 1.0e2, 1.0e8))

    def _read_parameters(self) -> dict:
        names = ('transducer', 'power_stage', 'sample_rate', 'block_size', 'duration',
                 'lockstep', 'lockstep_timeout', 'command_timeout', 'hold_start', 'seed',
                 'rc_resistance', 'rc_capacitance', 'probe_frequency', 'probe_amplitude',
                 'initial_voltage', 'current_sampling', 'mechanics', 'blocked_strain',
                 'drive_step_times', 'drive_step_strains', 'drive_time_constant',
                 'tube_set_modulus', 'tube_creep_modulus', 'tube_axial_viscosity',
                 'tube_hoop_viscosity')
        return {n: self.get_parameter(n).value for n in names}

    def _make_model(self, p: dict) -> BenchModel:
        options = ModelOptions(**{f.name: p[f.name] for f in dataclasses.fields(ModelOptions)})
        return make_bench_model(p['transducer'], p['power_stage'], sample_rate=p['sample_rate'],
                                seed=p['seed'], options=options)

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == 'hold_start':
                if self._started and param.value:
                    return SetParametersResult(
                        successful=False, reason='hold_start: the bench has started already')
                self._hold_start = param.value
            elif param.name == 'lockstep_timeout':
                self._timeout = param.value
        return SetParametersResult(successful=True)

    # -- inputs --------------------------------------------------------------------------
    def _on_load(self, msg: Float64) -> None:
        if not math.isfinite(msg.data):
            self.get_logger().warning(
                f'load: rejected non-finite force {msg.data}; keeping {self._load_force:g} N',
                throttle_duration_sec=1.0)
            return
        self._load_force = msg.data

    def _on_command(self, msg: ActuatorCommand) -> None:
        if self.timing is not None:
            self.timing.answered.setdefault(msg.last_index, time.monotonic())
        self._last_command_at = time.monotonic()
        if self._safe:
            self._safe = False
            self.get_logger().info('commands are back: the watchdog releases the output')
        try:
            self._command = Command(
                mode=msg.mode, voltage=msg.voltage, power=msg.power,
                peak_current=msg.peak_current)
        except BenchModelError as err:
            self.get_logger().warning(
                f'command: rejected ({err}); holding the last command',
                throttle_duration_sec=1.0)
        if self._lockstep and self._started and self._blocks.answers(msg.last_index):
            self._step()

    # -- the block loop --------------------------------------------------------------------
    def _graph_ready(self) -> bool:
        # A controller (any command publisher) is what a lockstep run cannot do without;
        # recorders are waited for by whoever sets hold_start (the runner does).
        return self._sub_command.get_publisher_count() > 0

    def _on_poll(self) -> None:
        now = time.monotonic()
        if not self._started:
            if self._hold_start or not self._graph_ready():
                self.get_logger().info(
                    'waiting to start: ' + ('hold_start is true' if self._hold_start else
                                            'no command publisher yet'),
                    throttle_duration_sec=5.0)
                return
            self._start(now)
            return
        if self._lockstep and not self._blocks.finished:
            if now - self._waiting_since > self._timeout:
                self.timeouts += 1
                self.get_logger().warning(
                    f'no command answered block {self._blocks.block - 1} within '
                    f'{self._timeout:g} s: holding the last command', throttle_duration_sec=1.0)
                self._step()

    def _start(self, now: float) -> None:
        self._started = True
        self._wall_start = now
        self.get_logger().info('starting')
        if self._lockstep:
            self._step()
        else:
            self._offset_ns = self.get_clock().now().nanoseconds
            self._last_command_at = now
            self._step()  # block 0 now, the next ones on the timer
            self._rt_timer = self.create_timer(
                self._clock_cfg.block_period, self._on_realtime_tick, clock=self._steady)

    def _watchdog(self) -> None:
        """Real time: no command for command_timeout -> command 0 V (module docstring)."""
        if self._safe or time.monotonic() - self._last_command_at <= self._command_timeout:
            return
        self._safe = True
        self.watchdog_trips += 1
        self._command = Command(mode=MODE_VOLTAGE, voltage=0.0)
        self.get_logger().error(
            f'no command for {self._command_timeout * 1e3:.0f} ms: commanding 0 V until a '
            'command arrives')

    def _on_realtime_tick(self) -> None:
        self._watchdog()
        due = int((time.monotonic() - self._wall_start) / self._clock_cfg.block_period) + 1
        late = due - self._blocks.block
        if late > 1:
            self.get_logger().warning(
                f'real time: {late - 1} block(s) behind', throttle_duration_sec=1.0)
        for _ in range(min(late, 10)):
            if self._blocks.finished:
                break
            self._step()

    def _step(self) -> None:
        if self._blocks.finished:
            return
        t_started = time.monotonic()
        n = self._clock_cfg.block_size
        fs = self._clock_cfg.sample_rate
        try:
            out = self._model.simulate_block(self._command, n, self._load_force)
        except BenchModelError as err:
            self.get_logger().error(
                f'block {self._blocks.block}: the model refused the command or load ({err}); '
                'applying 0 V and no load instead')
            self._command = Command()
            out = self._model.simulate_block(self._command, n, 0.0)
        trips = getattr(self._model, 'protection_events', 0)
        if trips > self.protection_events:
            self.protection_events = trips
            self.get_logger().warning(
                f'block {self._blocks.block}: over-voltage protection: the field energy or '
                'v_p is beyond the cut-off, the power stage discharges whatever the command '
                f'({trips} trip(s) so far)', throttle_duration_sec=1.0)
        first, last = self._blocks.advance()
        if self._lockstep:
            self._pub_clock.publish(ClockMsg(clock=stamp_of(first + n, fs)))
        if self.timing is not None:
            self.timing.started[last] = t_started
            self.timing.published[last] = time.monotonic()
        self._publish_block(out, first, last)
        self._waiting_since = time.monotonic()
        if self._blocks.finished:
            wall = self._waiting_since - self._wall_start
            sim = self._blocks.time_of(self._blocks.first_index)
            self.get_logger().info(
                f'run complete: {self._blocks.block} blocks, {sim:g} s sim in {wall:.2f} s wall '
                f'(real-time factor {sim / max(wall, 1e-9):.1f}), {self.timeouts} timeout(s)'
                + (f', {self.protection_events} over-voltage protection trip(s)'
                   if self.protection_events else ''))

    def _publish_block(self, out, first: int, last: int) -> None:
        fs = self._clock_cfg.sample_rate
        t = out.truth
        truth = BenchTruth(
            last_index=last, displacement=t.displacement, strain=t.strain, force=t.force,
            capacitance=t.capacitance, charge=t.charge, energy=t.energy, voltage_p=t.voltage_p)
        truth.header.stamp = stamp_of(last, fs, self._offset_ns)
        self._pub_truth.publish(truth)
        for pub, data in ((self._pub_voltage, out.voltage), (self._pub_current, out.current)):
            block = SampleBlock(first_index=first, sample_rate=fs, data=data.tolist())
            block.header.stamp = stamp_of(first, fs, self._offset_ns)
            pub.publish(block)

    @property
    def finished(self) -> bool:
        """True once the configured duration has been simulated."""
        return self._blocks.finished


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(BenchNode, args))
