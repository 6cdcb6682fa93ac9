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
the last command (DESIGN.md), but only ``safe_after_timeouts - 1`` times in a row: at the
``safe_after_timeouts``-th consecutive timeout without any command (default 3) it commands
0 V, says so once (``safe_stops``), and the next command releases it, so a SIGKILLed
controller does not leave its last high command held block after block.

Who may command (issue 11). Any participant of the DDS domain can publish ``command``, and the
PyPI Fast DDS build has no security plugins (README, "Who may command the rig"). The bench
therefore applies the commands of one node only: ``commander`` (a node name, relative names
in the bench's namespace), or by default the first node it hears a command from; it goes by
the node's name, so a restarted controller is accepted again. Each command is attributed to
its publisher by the GID the middleware delivers with it
(:class:`de_node_common.publisher_tagged_reader.PublisherTaggedReader`,
since rclpy does not pass it on) and the GID to a node name by the graph. Every other
publisher's commands are ignored and counted (``commands_ignored``), with one warning per
publisher. A publisher the graph cannot name yet is held back up to 5 s, then ignored
(``commands_unidentified``). Where the GID is not available (another rmw, another struct
layout) the bench says so at start and takes every publisher's commands, as before.

One answer per block: of several commands answering the same block (``last_index`` that
block's last sample: two controllers of the same name, a replayed stream) the first applies;
every later one, and any answer to a block older than the last one answered, is counted
(``duplicate_answers``, warned once per second with the count) and dropped, in lockstep and
in real time. Commands whose ``last_index`` answers no block are taken as they come (the
newest applies).

Ratings (:func:`de_hw_sim.models.rated_limits`): ``rated_voltage`` (tube/hva 2 kV, stack/flyback
3 kV, rc/ideal 5 kV) and, for the stack, ``rated_energy`` (27 mJ, the converter's cut-off) are
read-only parameters, which a lab may lower at start but not raise; a controller can read
them. A VOLTAGE command beyond +-``rated_voltage`` is clipped to it and counted
(``commands_clipped``, warned once per second with the count); on the stack the ratings are
the flyback's cut-off and over-voltage protection levels. A ``load`` force outside what the
model takes (tube: -m g .. 1 N, free stack: -1000 .. 50 N) or not finite is refused, counted
(``loads_refused``) and the last one kept. A block with a non-finite sample or truth field
(beyond those a bench does not measure) is never published: the model is run again at 0 V
and no load, and if that fails too the bench stops publishing and says why.

Over-voltage protection (stack/flyback, :mod:`de_hw_sim.flyback`): when the field energy or
``v_p`` passes the converter's cut-off (27 mJ, 3 kV), e.g. as a released stack relaxes, the
power stage discharges whatever the command. The bench logs it (a warning, at most once a
second, with the number of trips so far, also in the run-complete line) and counts it in
``protection_events``; the ``truth`` message is unchanged (DESIGN.md).

End of a run (issue 12): with a ``duration`` the bench stops simulating once it is reached
("run complete"). Started as its own process (``run_node``), it then exits 0 once every
subscriber has acknowledged the last blocks (at most ``DELIVERY_TIMEOUT`` later), unless
``exit_when_done`` is false. That parameter defaults to false when ``hold_start`` is true at
start: a runner that gates the start (``de_run --separate-processes``) also ends the run, after
its recorder has drained, and would see an early exit as a failed child.
"""

from __future__ import annotations

import array
import dataclasses
import math
import sys
import threading
import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_node_common.codes import MODE_VOLTAGE
from de_node_common.node_main import run_node
from de_node_common.params import bool_param
from de_node_common.params import check_choice
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import text_param
from de_node_common.qos import DATA_QOS
from de_node_common.codes import SAFE_LAST_INDEX
from de_node_common.scheduling import POLICIES
from de_node_common.scheduling import raise_priority
from de_node_common.stamps import stamp_of
from de_node_common.status import NodeStatus
from de_node_common.topics import CLOCK
from de_node_common.topics import COMMAND
from de_node_common.topics import CURRENT
from de_node_common.topics import LOAD
from de_node_common.topics import TRUTH
from de_node_common.topics import VOLTAGE
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock
from rclpy.clock import ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.driver import driver_options
from de_hw_sim.driver import make_driver
from de_hw_sim.driver import ModelDriver
from de_hw_sim.driver import TRUTH_FIELDS
from de_hw_sim.lockstep import BlockClock
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.lockstep import BlockTiming
from de_hw_sim.lockstep import LockstepError
from de_hw_sim.models import clip_to_rating
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.models import non_finite
from de_hw_sim.models import rated_limits
from de_hw_sim.models import UNMEASURED_TRUTH
from de_node_common.publisher_tagged_reader import PublisherTaggedReader
from de_node_common.publisher_tagged_reader import qualified_node_name
from de_hw_sim.tube import TubeConfig
from de_hw_sim.watchdog import CommandWatchdog
from de_hw_sim.watchdog import LOOK_AGAIN
from de_hw_sim.watchdog import TRIP

LOOK_AGAIN_MIN = 0.002  # s wall: the shortest second look of a late tick (watchdog.py)
LATE_TICK_MIN = 0.0005  # s wall: a tick later than this (and a tenth of a block) is late
LOOK_AGAIN_PERIOD = 0.0005  # s wall between two looks
PENDING_TIMEOUT = 5.0  # s wall: how long a command of a publisher the graph cannot name waits
PENDING_MAX = 100  # commands held per such publisher
DELIVERY_TIMEOUT = 2.0  # s wall: the longest a finished bench waits for its last blocks' acks
REALTIME_BLOCK_MIN = 0.002  # s: the shortest block the stack loop held in real time (RUNNING.md)
SLOW_BLOCKS = 1.0  # s: a block longer than this is warned of (too slow to control)
SHUTDOWN_BLOCKS_MAX = 50  # blocks the bench runs at 0 V on its way out, at most
SAFE_LEVEL = 0.05  # of rated_voltage: the block mean at which the output counts as safe
TIMEOUT_LOG_PERIOD = 30.0  # s wall between two lockstep-timeout warnings (each with the count)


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
            self._driver = self._make_driver(p)
            self._model = getattr(self._driver, 'model', self._driver)
            self._scheduling = check_choice('scheduling', p['scheduling'], POLICIES)
            if self._driver.paced and p['lockstep']:
                raise BenchModelError(
                    f'driver {p["driver"]} is paced by its hardware: it runs in real time only '
                    '(lockstep false, de_run --realtime)')
            commander = p['commander']
            self._commander = (qualified_node_name(commander, self.get_namespace())
                               if commander else None)
        except (LockstepError, BenchModelError, ValueError) as err:
            self.get_logger().fatal(f'bad parameters: {err}')
            raise
        if p['driver']:
            self._pair = (getattr(self._driver, 'transducer', 'driver'), 'driver')
            self._unmeasured = frozenset(getattr(self._driver, 'unmeasured', TRUTH_FIELDS))
        else:
            self._pair = (p['transducer'], p['power_stage'])
            self._unmeasured = UNMEASURED_TRUTH[self._pair]
        self._load_range = getattr(self._model, 'load_range', (-math.inf, math.inf))
        self._sets_load = callable(getattr(self._driver, 'set_load', None))
        self._paced_stop = threading.Event()
        self._paced_thread: threading.Thread | None = None
        # a paced driver's thread publishes; the callbacks that touch the same state take this
        self._lock = threading.Lock()
        self._rated_voltage = p['rated_voltage']
        self._blocks = BlockClock(self._clock_cfg)
        self._lockstep = p['lockstep']
        self._timeout = p['lockstep_timeout']
        self._safe_after = p['safe_after_timeouts']
        period = self._clock_cfg.block_period
        self._command_timeout = p['command_timeout'] or 1.5 * period
        # a late tick looks again for half a block (at least 2 ms) before it trips
        self._watchdog = CommandWatchdog(
            timeout=self._command_timeout, grace=max(0.5 * period, LOOK_AGAIN_MIN),
            late_after=max(0.1 * period, LATE_TICK_MIN))
        self._safe = False  # the safe command (0 V) of the watchdog or of a lockstep stop holds
        self.blocks_late = 0  # real time: blocks simulated more than a block period after due
        self.safe_blocks = 0  # blocks simulated under the safe command
        self.lost_blocks = 0  # blocks a paced source failed to deliver (0 for a model)
        self._commander_present = False
        self.protection_events = 0  # over-voltage protection trips of the power stage
        self._hold_start = p['hold_start']
        self._exit_when_done = p['exit_when_done']
        self._finished_at: float | None = None  # monotonic time of "run complete"
        self._exit_said = False
        self._command = Command()
        self._load_force = 0.0
        self._started = False
        self.failed = False  # the model could not give a finite block: nothing more published
        self._waiting_since = 0.0
        self._wall_start = 0.0
        self._offset_ns = 0
        self.timeouts = 0
        self._quiet_timeouts = 0  # lockstep timeouts since the last accepted command
        self.safe_stops = 0  # lockstep: 0 V after safe_after_timeouts timeouts in a row
        self.commands_ignored = 0  # from a node other than the commander
        self.model_refusals = 0  # blocks whose command or load the model refused
        self.commands_unidentified = 0  # from a publisher the graph did not name in time
        self.duplicate_answers = 0  # a second answer to a block already answered
        self.commands_clipped = 0  # VOLTAGE commands beyond rated_voltage
        self.loads_refused = 0  # load forces outside the model's range or not finite
        self._last_answer = -1  # last_index of the newest block answer applied
        self.timing: BlockTiming | None = None  # diagnostic, see BlockTiming

        self._pub_voltage = self.create_publisher(SampleBlock, VOLTAGE, DATA_QOS)
        self._pub_current = self.create_publisher(SampleBlock, CURRENT, DATA_QOS)
        self._pub_truth = self.create_publisher(BenchTruth, TRUTH, DATA_QOS)
        self._pub_clock = self.create_publisher(ClockMsg, CLOCK, DATA_QOS)
        # One message per topic, refilled per block (publish serialises it at once): a message
        # built per block cost about 6 us each, a refill about 1 us.
        self._msg_voltage = SampleBlock(sample_rate=self._clock_cfg.sample_rate)
        self._msg_current = SampleBlock(sample_rate=self._clock_cfg.sample_rate)
        self._msg_truth = BenchTruth()
        self._msg_clock = ClockMsg()
        # Commands: the tagged reader attributes each to its publisher; the raw subscription
        # on the same topic wakes the bench (and is the data path where there is no reader).
        self._command_topic = self.resolve_topic_name(COMMAND)
        self._senders: dict[bytes, str | None] = {}  # GID -> node name (None: not known)
        self._commander_gid: bytes | None = None
        self._warned: set[bytes] = set()
        self._pending: dict[bytes, list[tuple[float, bytes]]] = {}
        self._doorbells = 0
        self._taken = 0
        self._lag_since: float | None = None
        try:
            self._reader: PublisherTaggedReader | None = PublisherTaggedReader(
                self, COMMAND, ActuatorCommand)
        except (OSError, AttributeError, TypeError) as err:
            self._reader = None
            self.get_logger().warning(
                f'the publisher of a command cannot be identified here ({err}): commands from '
                'every publisher are taken')
        self._sub_command = self.create_subscription(
            ActuatorCommand, COMMAND, self._on_doorbell, DATA_QOS, raw=True
        )
        self.create_subscription(Float64, LOAD, self._on_load, DATA_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._steady = steady
        self._poll = self.create_timer(0.02, self._on_poll, clock=steady)
        # the tagged reader can lag the doorbell by microseconds (two readers, one sample)
        self._retry = self.create_timer(0.0005, self._on_retry, clock=steady)
        self._retry.cancel()
        self._retry_armed = False
        self._rt_timer = None
        self._look_timer = self.create_timer(LOOK_AGAIN_PERIOD, self._on_look_again,
                                             clock=steady)
        self._look_timer.cancel()
        self._polls = 0
        self.status = NodeStatus(self)
        what = (f'driver {p["driver"]} ({"paced by its hardware" if self._driver.paced else "unpaced"})'
                if p['driver'] else f'{p["transducer"]}/{p["power_stage"]} ({p["mechanics"]})')
        self.get_logger().info(
            f'bench {what}: '
            f'{self._clock_cfg.sample_rate:g} Hz, '
            f'{self._clock_cfg.block_size} samples per block, '
            f'{"lockstep" if self._lockstep else "real time"}, '
            f'duration {self._clock_cfg.duration:g} s (0: no end)'
            + (f'; per-sample kernel {self._model.kernel}' if hasattr(self._model, 'kernel')
               else '')
        )
        if not self._lockstep and period < REALTIME_BLOCK_MIN:
            self.get_logger().warning(
                f'real time with {period * 1e3:.3g} ms blocks: below the {REALTIME_BLOCK_MIN * 1e3:g} '
                'ms a real-time loop held on a 2-core host (docs/RUNNING.md, the real-time '
                'envelope): expect late blocks and watchdog trips')
        if period > SLOW_BLOCKS:
            # accepted (an open-loop study may want it), said: a controller answers once a block
            self.get_logger().warning(
                f'block_size {self._clock_cfg.block_size}: one block every {period:g} s; a '
                'controller answers once per block, so it corrects that seldom (the papers: '
                '31.25 ms and 50 us)')
        self.get_logger().info(
            f'commands from {self._commander or "the first node heard"} only; VOLTAGE '
            f'commands beyond +-{self._rated_voltage:g} V clipped'
            + (f'; lockstep: 0 V after {self._safe_after} timeouts in a row'
               if self._lockstep else ''))

    def command_safe_output(self, reason: str = 'stopping') -> bool:
        """
        Stop with the output at the safe command: 0 V applied, and the blocks published until
        their mean is within ``SAFE_LEVEL`` of 0 (at most ``SHUTDOWN_BLOCKS_MAX``), so that a
        recorder, a monitor or ``de_conform`` sees the terminal reach 0 V before the bench
        leaves. ``run_node`` calls it on SIGINT / SIGTERM, a runner at the end of its run.
        Idempotent; returns True once the output was seen safe.
        """
        if getattr(self, '_stopped_safe', None) is not None:
            return self._stopped_safe
        self._stopped_safe = False
        if not self._started or self.failed or self._driver is None:
            return False
        self._paced_stop.set()
        if self._paced_thread is not None:
            self._paced_thread.join(timeout=2.0)
        self._safe = True
        self._command = Command(mode=MODE_VOLTAGE, voltage=0.0)
        self._driver.safe()
        level = SAFE_LEVEL * self._rated_voltage
        blocks = 0
        if not self._blocks.finished:  # a finished run publishes nothing after its end
            while blocks < SHUTDOWN_BLOCKS_MAX and not self.failed:
                t_started = time.monotonic()
                try:
                    out = self._simulate(self._command, self._load_force)
                except Exception as err:  # a model or a user's driver: the stop goes on
                    self.get_logger().error(f'{reason}: a block at 0 V failed ({err})')
                    break
                self._emit(out, t_started)
                blocks += 1
                if abs(float(np.mean(out.voltage))) <= level:
                    self._stopped_safe = True
                    break
            for pub in (self._pub_voltage, self._pub_current, self._pub_truth):
                pub.wait_for_all_acked(Duration(seconds=0.5))
        self.get_logger().info(
            f'{reason}: the output is at the safe command (0 V)'
            + (f', the terminal within {level:g} V after {blocks} block(s)' if blocks else ''))
        return self._stopped_safe

    def destroy_node(self) -> None:
        """
        The driver to the safe output and closed, the tagged command reader finalised (it lives
        on this node's rcl node), then the node.
        """
        stop = getattr(self, '_paced_stop', None)
        if stop is not None:
            stop.set()
        if getattr(self, '_paced_thread', None) is not None:
            self._paced_thread.join(timeout=2.0)
        driver, self._driver = getattr(self, '_driver', None), None
        if driver is not None:
            try:
                driver.safe()
                driver.close()
            except Exception as err:  # a user's driver: say it, and go on shutting down
                self.get_logger().error(f'driver: safe()/close() failed on shutdown: {err}')
            else:
                if getattr(self, '_started', False):
                    self.get_logger().info('stopping: the driver is at the safe output (0 V)')
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        super().destroy_node()

    # -- parameters --------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = self.declare_parameter
        d('transducer', 'rc', text_param(
            'transducer model: rc (series-RC reference load), tube, stack'))
        d('power_stage', 'ideal', text_param(
            'power stage: ideal (voltage source, with rc), hva (with tube), flyback (with stack)'))
        d('sample_rate', 1024.0, float_param('sample rate, Hz', 1.0, 1.0e7))
        d('block_size', 32, int_param('samples per block (>= 1)', 1, 1_000_000))
        d('duration', 0.0, float_param('sim time to run, s (0: no end)', 0.0, 1.0e9))
        d('lockstep', True, bool_param(
            'true: wait for the answering command each block and publish /clock; '
            'false: pace to wall-clock time and use the latest command'))
        d('lockstep_timeout', 1.0, float_param(
            'wall time to wait for the answering command before holding the last one, s',
            0.001, 3600.0, read_only=False))
        d('safe_after_timeouts', 3, int_param(
            'lockstep: consecutive timeouts without any command after which the bench '
            'commands 0 V (until a command arrives), 1', 1, 1000))
        d('commander', '', text_param(
            'the node whose commands the bench applies (relative names in the '
            "bench's namespace); empty: the first node heard. Commands from any "
            'other node are ignored and counted'))
        d('command_timeout', 0.0, float_param(
            'real time: wall time without a command after which the bench commands 0 V, s '
            '(0: 1.5 block periods)', 0.0, 3600.0))
        d('hold_start', False, bool_param(
            'true: do not start until this is set to false (a runner sets it once '
            'its recorder is connected); false: start once a command publisher is '
            'present', read_only=False))
        d('exit_when_done', not self.get_parameter('hold_start').value, bool_param(
            'a bench process with a duration exits 0 once the run is complete and '
            'its last blocks are delivered; false: it stays up until stopped '
            '(default: true, false when hold_start is true at start: a runner '
            'that gates the start also ends the run)', read_only=False))
        d('seed', 0, int_param('seed of the measurement noise', 0, 2**31 - 1))
        d('scheduling', 'none', text_param(
            'real time: the process\'s scheduling from the start on (de_node_common.scheduling): '
            'fifo (SCHED_FIFO where permitted, else a lower niceness), nice, none (de_run '
            '--realtime raises its whole rig itself)'))
        d('driver', '', text_param(
            "a lab's driver instead of a model: package.module:Class or path/to/file.py:Class "
            '(de_hw_sim.driver; docs/DRIVER.md); empty: the model of transducer/power_stage'))
        d('driver_options', '', text_param(
            "the driver's constructor keyword arguments (driver only): name=value,name=value "
            '(each value read as YAML: paced=true,rated_voltage=800.0) or a JSON object'))
        d('rc_resistance', 1.0e6, float_param('RC load: series resistance R, ohm', 1e-3, 1e15))
        d('rc_capacitance', 1.0e-9, float_param('RC load: capacitance C, F', 1e-18, 1e3))
        d('probe_frequency', 32.0, float_param('tube/hva: probing sine frequency, Hz',
                                               0.0, 1.0e6))
        d('probe_amplitude', 100.0, float_param('tube/hva: probing sine amplitude, V (0: off)',
                                                0.0, 1.0e4))
        d('initial_voltage', 0.0, float_param('stack/flyback: voltage across C_p at t = 0, V',
                                              0.0, 1.0e4))
        d('current_sampling', 'instantaneous', text_param(
            'tube/hva current monitor: instantaneous (sampled at the sample '
            'instants, the paper\'s dSPACE) or mean (each sample the mean over its '
            'interval: charge-conserving, for charge-integrating estimators)'))
        d('mechanics', 'free', text_param(
            'stack/flyback: free (the load force acts), blocked (strain held at '
            'blocked_strain; truth.force = the holding force) or position (the '
            'drive steps the strain; load ignored)'))
        d('blocked_strain', 0.0, float_param(
            'stack/flyback, mechanics blocked: compression strain held, 1', -0.4, 0.8))
        d('drive_step_times', [0.0], text_param(
            'stack/flyback, mechanics position: times of the drive strain steps, '
            's (increasing, the first 0: the initial strain)'))
        d('drive_step_strains', [0.0], text_param(
            'stack/flyback, mechanics position: compression strain reference from '
            'each step time on, 1'))
        d('drive_time_constant', 1.0e-3, float_param(
            'stack/flyback, held mechanics: time constant of the drive\'s critically damped '
            'response, s', 1.0e-6, 10.0))
        # The tube's viscoelastic parameters (de_hw_sim.tube; de_identify fits them to Table II).
        d('tube_set_modulus', TubeConfig.set_modulus, float_param(
            'tube/hva: modulus of the set network mu_set, Pa', 1.0e2, 1.0e7))
        d('tube_creep_modulus', TubeConfig.creep_modulus, float_param(
            'tube/hva: modulus of the axial creep branch k_c, Pa', 1.0e2, 1.0e7))
        d('tube_axial_viscosity', TubeConfig.axial_viscosity, float_param(
            'tube/hva: axial dashpot eta_1, Pa s', 1.0e2, 1.0e8))
        d('tube_hoop_viscosity', TubeConfig.hoop_viscosity, float_param(
            'tube/hva: hoop dashpot eta_2, Pa s', 1.0e2, 1.0e8))
        # The actuator's ratings (de_hw_sim.models.rated_limits): at most the pair's own, so a
        # controller that reads them never sees more than the hardware takes.
        self._user_driver = None
        self._driver_error: BenchModelError | None = None
        spec = self.get_parameter('driver').value
        try:
            if spec:
                self._user_driver = self._build_user_driver(spec)
                voltage = self._user_driver.rated_voltage
                energy = getattr(self._user_driver, 'rated_energy', None)
            else:
                voltage, energy = rated_limits(self.get_parameter('transducer').value,
                                               self.get_parameter('power_stage').value)
        except BenchModelError as err:
            self._driver_error = err  # _make_driver raises it (a pair we do not simulate)
            return
        d('rated_voltage', voltage, float_param(
            'rated actuation command magnitude, V: VOLTAGE commands beyond it are clipped and '
            f'counted (at most this pair\'s {voltage:g} V; stack/flyback: also the converter\'s '
            'cut-off)', 0.0, voltage))
        if energy is not None:
            d('rated_energy', energy, float_param(
                'stack/flyback: rated field energy U_c,diel,max, J: the converter\'s cut-off '
                f'and over-voltage protection level (at most {energy:g} J)', 0.0, energy))

    def _read_parameters(self) -> dict:
        names = ('transducer', 'power_stage', 'sample_rate', 'block_size', 'duration',
                 'lockstep', 'lockstep_timeout', 'safe_after_timeouts', 'commander',
                 'command_timeout', 'hold_start', 'exit_when_done', 'seed',
                 'rc_resistance', 'rc_capacitance', 'probe_frequency', 'probe_amplitude',
                 'initial_voltage', 'current_sampling', 'mechanics', 'blocked_strain',
                 'drive_step_times', 'drive_step_strains', 'drive_time_constant',
                 'tube_set_modulus', 'tube_creep_modulus', 'tube_axial_viscosity',
                 'tube_hoop_viscosity', 'driver', 'scheduling')
        p = {n: self.get_parameter(n).value for n in names}
        for name in ('rated_voltage', 'rated_energy'):
            p[name] = self.get_parameter(name).value if self.has_parameter(name) else None
        return p

    def _build_user_driver(self, spec: str):
        options = driver_options(self.get_parameter('driver_options').value)
        driver = make_driver(spec, sample_rate=self.get_parameter('sample_rate').value,
                             block_size=self.get_parameter('block_size').value, options=options)
        try:
            driver.open()
        except Exception as err:  # the user's hardware: its refusal, in one line
            raise BenchModelError(f'driver {spec}: open() failed: {err}') from None
        return driver

    def _make_driver(self, p: dict):
        if self._user_driver is not None:
            return self._user_driver
        if self._driver_error is not None and not p['driver']:
            # the pair's own message (make_bench_model knows the pairs)
            make_bench_model(p['transducer'], p['power_stage'], sample_rate=p['sample_rate'],
                             seed=p['seed'], options=ModelOptions())
        if self._driver_error is not None:
            raise self._driver_error
        options = ModelOptions(**{f.name: p[f.name] for f in dataclasses.fields(ModelOptions)})
        model = make_bench_model(p['transducer'], p['power_stage'], sample_rate=p['sample_rate'],
                                 seed=p['seed'], options=options)
        return ModelDriver(model, p['rated_voltage'])

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == 'hold_start':
                if self._started and param.value:
                    return SetParametersResult(
                        successful=False, reason='hold_start: the bench has started already')
                self._hold_start = param.value
            elif param.name == 'lockstep_timeout':
                self._timeout = param.value
            elif param.name == 'exit_when_done':
                self._exit_when_done = param.value
        return SetParametersResult(successful=True)

    # -- inputs --------------------------------------------------------------------------
    def _on_load(self, msg: Float64) -> None:
        with self._lock:
            self._on_load_locked(msg)

    def _on_load_locked(self, msg: Float64) -> None:
        low, high = self._load_range
        if not (math.isfinite(msg.data) and low <= msg.data <= high):
            self.loads_refused += 1
            self.get_logger().warning(
                f'load: refused {msg.data:g} N (not finite, or outside the '
                f'{self._pair[0]} model\'s {low:.4g} .. {high:g} N); keeping '
                f'{self._load_force:g} N ({self.loads_refused} refused so far)',
                throttle_duration_sec=1.0)
            return
        self._load_force = msg.data

    def _on_doorbell(self, raw: bytes) -> None:
        with self._lock:
            self._on_doorbell_locked(raw)

    def _on_doorbell_locked(self, raw: bytes) -> None:
        """A command arrived: take it (and any others) from the tagged reader."""
        if self._reader is None:  # no publisher identity: the message itself, sender unknown
            self._on_command(deserialize_message(raw, ActuatorCommand), None, None)
            return
        self._doorbells += 1
        self._take_commands()

    def _on_retry(self) -> None:
        with self._lock:
            self._on_retry_locked()

    def _on_retry_locked(self) -> None:
        if self._lag_since is not None and time.monotonic() - self._lag_since > 0.05:
            self._taken = self._doorbells  # it reached the doorbell only (matched earlier)
        self._take_commands()

    def _take_commands(self) -> None:
        try:
            tagged = self._reader.take()
        except OSError as err:
            self.get_logger().error(
                f'the tagged command reader failed ({err}): from now on commands from every '
                'publisher are taken')
            self._reader.close()
            self._reader = None
            return
        for gid, raw in tagged:
            self._taken += 1
            self._route(gid, raw)
        if not self._lockstep:
            return  # real time: every tick takes what waits; a lag costs at most a block
        if self._taken >= self._doorbells:
            self._doorbells = self._taken  # the doorbell's shallower history may drop some
            self._lag_since = None
            if self._retry_armed:
                self._retry.cancel()
                self._retry_armed = False
        elif not self._retry_armed:
            self._lag_since = time.monotonic()
            self._retry.reset()
            self._retry_armed = True

    def _refresh_publishers(self) -> None:
        """GID -> node name of every publisher of ``command`` the graph knows."""
        names = {}
        for info in self.get_publishers_info_by_topic(self._command_topic):
            node = info.node_name
            known = node and node != '_NODE_NAME_UNKNOWN_'
            names[bytes(info.endpoint_gid[:16])] = (
                info.node_namespace.rstrip('/') + '/' + node if known else None)
        self._senders = names

    def _route(self, gid: bytes, raw: bytes) -> None:
        """Hand a tagged command on with its sender, or hold it until the graph names it."""
        queue = self._pending.get(gid)
        if queue is None:
            sender = self._senders.get(gid)
            if sender is None:
                self._refresh_publishers()
                sender = self._senders.get(gid)
            if sender is not None:
                self._on_command(deserialize_message(raw, ActuatorCommand), sender, gid)
                return
            queue = self._pending[gid] = []
        queue.append((time.monotonic(), raw))
        if len(queue) > PENDING_MAX:
            queue.pop(0)
            self.commands_unidentified += 1

    def _flush_pending(self) -> None:
        """Commands held for their publisher's name: on once named, dropped after 5 s."""
        self._refresh_publishers()
        now = time.monotonic()
        for gid in list(self._pending):
            queue = self._pending[gid]
            sender = self._senders.get(gid)
            if sender is not None:
                del self._pending[gid]
                for _, raw in queue:
                    self._on_command(deserialize_message(raw, ActuatorCommand), sender, gid)
                continue
            while queue and now - queue[0][0] > PENDING_TIMEOUT:
                queue.pop(0)
                self.commands_unidentified += 1
                self._warn_once(
                    gid, f'command from a publisher the graph has not named within '
                    f'{PENDING_TIMEOUT:g} s: ignored, and its further ones counted '
                    f'({self.commands_unidentified} so far)')
            if not queue:
                del self._pending[gid]

    def _warn_once(self, gid: bytes | None, message: str) -> None:
        """Log ``message`` as a warning unless one was logged for this publisher already."""
        if gid not in self._warned:
            self._warned.add(gid)
            self.get_logger().warning(message)

    def _accept_sender(self, sender: str | None, gid: bytes | None) -> bool:
        """True if ``sender`` may command this bench (module docstring, "Who may command")."""
        if sender is None:
            return True  # no publisher identity here (said at start)
        if self._commander is None:
            # a warning: whoever publishes command first on the domain takes the bench
            # (de_run names its controller; a bench started alone has only this)
            self._commander = sender
            self.get_logger().warning(
                f'commander: {sender}, the first node heard (set parameter commander to name '
                'it); commands from any other node are ignored and counted')
        if sender != self._commander:
            self.commands_ignored += 1
            self._warn_once(
                gid, f'command from {sender} ignored: this bench takes commands from '
                f'{self._commander} only (parameter commander); that publisher\'s further '
                f'commands are counted, not logged ({self.commands_ignored} ignored so far)')
            return False
        if gid != self._commander_gid:
            previous, self._commander_gid = self._commander_gid, gid
            if previous is not None and previous in self._senders:
                self._warn_once(
                    gid, f'a second publisher of command in {sender} (two nodes of that name, '
                    'or a restart the graph has not noticed yet): the first answer to each '
                    'block applies, later ones are counted as duplicates')
            elif previous is not None:
                self.get_logger().info(f'{sender} commands again (a new publisher: restarted)')
        return True

    def _answered_already(self, last_index: int) -> bool:
        """True if ``last_index`` answers a published block at or before the last answered."""
        return (last_index <= self._last_answer and last_index < self._blocks.first_index
                and (last_index + 1) % self._clock_cfg.block_size == 0)

    def _on_command(self, msg: ActuatorCommand, sender: str | None,
                    gid: bytes | None) -> None:
        if not self._accept_sender(sender, gid):
            return
        if self._answered_already(msg.last_index):
            self.duplicate_answers += 1
            self.get_logger().warning(
                f'command answering block {msg.last_index // self._clock_cfg.block_size} '
                f'(last_index {msg.last_index}) after an answer to it or a later block: dropped, '
                f'the first answer applies ({self.duplicate_answers} duplicate(s) so far)',
                throttle_duration_sec=1.0)
            return
        if msg.last_index == SAFE_LAST_INDEX:
            self.get_logger().info(
                f'{sender or "the controller"} stops: it commands the safe output '
                f'({msg.voltage:g} V) and nothing after it')
        if self.timing is not None:
            self.timing.answered.setdefault(msg.last_index, time.monotonic())
        self._watchdog.heard(time.monotonic())
        self._quiet_timeouts = 0
        if self._safe:
            self._safe = False
            self.get_logger().info(
                'commands are back: the safe command is released '
                f'({self.watchdog_trips + self.safe_stops} fall-back(s) so far, said at most '
                'once a second)', throttle_duration_sec=1.0)
        try:
            command = Command(
                mode=msg.mode, voltage=msg.voltage, power=msg.power,
                peak_current=msg.peak_current)
        except BenchModelError as err:
            self.get_logger().warning(
                f'command: rejected ({err}); holding the last command',
                throttle_duration_sec=1.0)
        else:
            self._command, clipped = clip_to_rating(command, self._rated_voltage)
            if clipped:
                self.commands_clipped += 1
                self.get_logger().warning(
                    f'command {msg.voltage:g} V is beyond the rated {self._rated_voltage:g} V '
                    f'of the {self._pair[0]}: clipped to {self._command.voltage:g} V '
                    f'({self.commands_clipped} clipped so far)', throttle_duration_sec=1.0)
        if (msg.last_index < self._blocks.first_index
                and (msg.last_index + 1) % self._clock_cfg.block_size == 0):
            self._last_answer = max(self._last_answer, msg.last_index)
        if self._lockstep and self._started and self._blocks.answers(msg.last_index):
            self._step()

    # -- the block loop --------------------------------------------------------------------
    def _graph_ready(self) -> tuple[bool, str]:
        # A controller (a command publisher, the commander if one is named) is what a lockstep
        # run cannot do without; recorders are waited for by whoever sets hold_start.
        if self._sub_command.get_publisher_count() == 0:
            return False, 'no command publisher yet'
        if self._reader is None:
            return True, ''
        self._refresh_publishers()
        names = set(self._senders.values())
        if self._commander is not None:
            return self._commander in names, f'no command publisher named {self._commander} yet'
        return bool(names - {None}), 'the graph has not named the command publisher yet'

    def _on_poll(self) -> None:
        with self._lock:
            self._on_poll_locked()

    def _on_poll_locked(self) -> None:
        now = time.monotonic()
        if self._pending:
            self._flush_pending()
        if not self._started:
            ready, why = (False, 'hold_start is true') if self._hold_start else self._graph_ready()
            if not ready:
                self.get_logger().info(f'waiting to start: {why}', throttle_duration_sec=5.0)
                return
            self._start(now)
            return
        self._polls += 1
        if self._polls % 25 == 0:  # twice a second: the counters, whether the commander is there
            self._update_status()
            self._check_commander_present()
        if self._lockstep and not self._blocks.finished and not self.failed:
            if now - self._waiting_since > self._timeout:
                self.timeouts += 1
                self._quiet_timeouts += 1
                block = self._blocks.block - 1
                if self._quiet_timeouts >= self._safe_after and not self._safe:
                    self._safe = True
                    self.safe_stops += 1
                    self._command = Command(mode=MODE_VOLTAGE, voltage=0.0)
                    self.get_logger().error(
                        f'no command for {self._quiet_timeouts} lockstep timeouts in a row '
                        f'(block {block}): commanding 0 V until a command arrives')
                else:
                    # One line with the count, not one per block: a graph that never answers
                    # (no estimate, no controller) times out on every block.
                    self.get_logger().warning(
                        f'no command answered block {block} within {self._timeout:g} s: '
                        + ('0 V held' if self._safe else 'holding the last command')
                        + f' ({self.timeouts} lockstep timeout(s) so far, said at most every '
                        f'{TIMEOUT_LOG_PERIOD:g} s)', throttle_duration_sec=TIMEOUT_LOG_PERIOD)
                self._step()

    def health(self) -> dict[str, int]:
        """The counters ``~/status`` carries: blocks, lateness, fall-backs, refusals."""
        counts = {'blocks': self._blocks.block, 'blocks_late': self.blocks_late,
                  'watchdog_trips': self.watchdog_trips, 'safe_blocks': self.safe_blocks,
                  'lost_blocks': self.lost_blocks, 'lockstep_timeouts': self.timeouts,
                  'safe_stops': self.safe_stops}
        for name in ('commands_ignored', 'commands_unidentified', 'duplicate_answers',
                     'commands_clipped', 'loads_refused', 'model_refusals',
                     'protection_events'):
            value = getattr(self, name)
            if value:
                counts[name] = value
        return counts

    def _update_status(self) -> None:
        for name, value in self.health().items():
            self.status.set(name, value)

    def _check_commander_present(self) -> None:
        """Say once when the commander's publisher leaves the graph, and what then holds."""
        if self._commander is None or self._reader is None:
            return
        self._refresh_publishers()
        present = self._commander in self._senders.values()
        if self._commander_present and not present:
            c = self._command
            held = (f'{c.voltage:g} V' if c.mode == MODE_VOLTAGE else
                    f'power {c.power:+d} at {c.peak_current:g} A')
            self.get_logger().warning(
                f'the commander {self._commander} left the graph; its last command '
                f'({held}) holds until ' + ('the lockstep timeouts command 0 V' if self._lockstep
                                            else 'the watchdog commands 0 V'))
        self._commander_present = present

    def _start(self, now: float) -> None:
        self._started = True
        self._wall_start = now
        self.get_logger().info('starting')
        if self._lockstep:
            self._step()
        else:
            if self._scheduling != 'none':
                self.get_logger().info(raise_priority(self._scheduling))
            if self._driver.paced:
                self._offset_ns = self.get_clock().now().nanoseconds
                self._watchdog.start(time.monotonic())
                self._start_paced()
                return
            # block 0 is computed before the clocks start: a first block that loads a compiled
            # kernel (0.3 s for the tube's) would otherwise put the bench 9 blocks behind (and
            # its stamps 0.3 s behind the wall clock)
            t_started = time.monotonic()
            out = self._compute()
            self._offset_ns = self.get_clock().now().nanoseconds
            self._wall_start = time.monotonic()
            self._watchdog.start(self._wall_start)
            if out is not None:
                self._emit(out, t_started)  # block 0 now, the next ones on the timer
            self._rt_timer = self.create_timer(
                self._clock_cfg.block_period, self._on_realtime_tick, clock=self._steady)

    @property
    def watchdog_trips(self) -> int:
        """Real time: how often the watchdog commanded 0 V (module docstring)."""
        return self._watchdog.trips

    def _on_look_again(self) -> None:
        self._look_timer.cancel()
        self._on_realtime_tick()

    # -- a driver paced by its hardware: its reads in a thread, the rules here ------------------
    def _start_paced(self) -> None:
        self._paced_thread = threading.Thread(target=self._read_paced, name='bench-driver-read',
                                              daemon=True)
        self._paced_thread.start()

    def _read_paced(self) -> None:
        """
        The reading thread: the newest command written, one blocking read, the block judged and
        published under the node's lock (the executor's callbacks take it too).
        """
        n = self._clock_cfg.block_size
        driver = self._driver
        while not self._paced_stop.is_set():
            try:
                driver.write(self._command)
                out = driver.read_block(n)
            except Exception as err:  # the user's hardware: its failure ends the run, said
                with self._lock:
                    self._stop_paced(f'read_block failed ({err})')
                return
            read_at = time.monotonic()
            looked = False
            while True:
                with self._lock:
                    if self._paced_stop.is_set():
                        return
                    verdict = self._paced_block(read_at, out, looked)
                if verdict != LOOK_AGAIN:
                    break
                looked = True
                time.sleep(LOOK_AGAIN_PERIOD)  # the executor and the middleware run meanwhile

    def _paced_block(self, read_at: float, out, looked: bool) -> str:
        """Judge the watchdog, then publish one block the driver read (under the lock)."""
        if self._reader is not None:
            self._take_commands()
        now = time.monotonic()
        verdict = self._watchdog.verdict(now, lateness=now - read_at)
        if verdict == LOOK_AGAIN:
            return verdict
        if verdict == TRIP:
            self._trip(now)
        bad = non_finite(out, self._unmeasured)
        if bad:
            self._stop_paced(f'a block with non-finite {", ".join(bad)}')
            return verdict
        if now - read_at > self._clock_cfg.block_period:
            self.blocks_late += 1
        self.lost_blocks = int(getattr(self._driver, 'lost_blocks', 0))
        self._emit(out, read_at)
        if self._blocks.finished:
            self._paced_stop.set()
            self._driver.safe()
        return verdict

    def _stop_paced(self, why: str) -> None:
        self.failed = True
        self._paced_stop.set()
        self.get_logger().fatal(f'driver: {why}: the bench stops publishing; the driver is put '
                                'to the safe output')
        try:
            self._driver.safe()
        except Exception as err:  # the user's driver: said, nothing more to do
            self.get_logger().fatal(f'driver: safe() failed too ({err})')

    def _trip(self, now: float) -> None:
        self._safe = True
        self._command = Command(mode=MODE_VOLTAGE, voltage=0.0)
        self.get_logger().error(
            f'no command for {self._watchdog.silence(now) * 1e3:.0f} ms (limit '
            f'{self._command_timeout * 1e3:.0f} ms): commanding 0 V until a command arrives '
            f'({self.watchdog_trips} watchdog trip(s) so far, said at most once a second)',
            throttle_duration_sec=1.0)

    def _on_realtime_tick(self) -> None:
        if self.failed or self._blocks.finished:
            return  # after "run complete" nothing is driven: no watchdog, no lateness
        if self._reader is not None:
            self._take_commands()  # what arrived while this tick waited counts as heard
        period = self._clock_cfg.block_period
        now = time.monotonic()
        lateness = now - (self._wall_start + self._blocks.block * period)
        verdict = self._watchdog.verdict(now, lateness)
        if verdict == LOOK_AGAIN:
            # the bench itself was late: its own callbacks and the middleware's threads may
            # hold the command; simulate nothing until it has looked again (watchdog.py)
            self._look_timer.reset()
            return
        self._look_timer.cancel()
        if verdict == TRIP:
            self._trip(now)
        due = int((now - self._wall_start) / period) + 1
        behind = due - self._blocks.block
        if behind > 1:
            self.get_logger().warning(
                f'real time: {behind - 1} block(s) behind ({self.blocks_late} late block(s) '
                'so far, said at most once a second)', throttle_duration_sec=1.0)
        for _ in range(min(behind, 10)):
            if self._blocks.finished or self.failed:
                break
            if now - (self._wall_start + self._blocks.block * period) > period:
                self.blocks_late += 1
            self._step()

    def _simulate(self, command: Command, load_force: float):
        """One block of the model; a block with a non-finite value is a BenchModelError."""
        driver = self._driver
        driver.write(command)
        if self._sets_load:
            driver.set_load(load_force)
        out = driver.read_block(self._clock_cfg.block_size)
        bad = non_finite(out, self._unmeasured)
        if bad:
            msg = f'non-finite {", ".join(bad)}'
            raise BenchModelError(msg)
        return out

    def _step(self) -> None:
        if self._blocks.finished or self.failed:
            return
        t_started = time.monotonic()
        out = self._compute()
        if out is not None:
            self._emit(out, t_started)

    def _compute(self):
        """The next block under the command in force (0 V and no load if the model refuses)."""
        try:
            out = self._simulate(self._command, self._load_force)
        except BenchModelError as err:
            # said at most once a second with the count (a POWER command to the tube is
            # refused at every block it is held)
            self.model_refusals += 1
            self.get_logger().error(
                f'block {self._blocks.block}: the model refused the command or load ({err}); '
                f'applying 0 V and no load instead ({self.model_refusals} block(s) so far)',
                throttle_duration_sec=1.0)
            self._command = Command()
            self._load_force = 0.0
            try:
                out = self._simulate(self._command, 0.0)
            except BenchModelError as again:
                self.failed = True
                self.get_logger().fatal(
                    f'block {self._blocks.block}: the model fails at 0 V and no load too '
                    f'({again}): the bench stops publishing')
                return None
        return out

    def _emit(self, out, t_started: float) -> None:
        """Publish one block (and /clock in lockstep); count it; say "run complete" at the end."""
        n = self._clock_cfg.block_size
        fs = self._clock_cfg.sample_rate
        trips = getattr(self._model, 'protection_events', 0)
        if trips > self.protection_events:
            self.protection_events = trips
            self.get_logger().warning(
                f'block {self._blocks.block}: over-voltage protection: the field energy or '
                'v_p is beyond the cut-off, the power stage discharges whatever the command '
                f'({trips} trip(s) so far)', throttle_duration_sec=1.0)
        if self._safe:
            self.safe_blocks += 1
        first, last = self._blocks.advance()
        if self._lockstep:
            self._msg_clock.clock = stamp_of(first + n, fs)
            self._pub_clock.publish(self._msg_clock)
        if self.timing is not None:
            self.timing.started[last] = t_started
            self.timing.published[last] = time.monotonic()
        self._publish_block(out, first, last)
        self._waiting_since = time.monotonic()
        if self._blocks.finished:
            self._finished_at = self._waiting_since
            wall = self._waiting_since - self._wall_start
            sim = self._blocks.time_of(self._blocks.first_index)
            counts = ', '.join(f'{value} {name.replace("_", " ")}' for name, value in (
                ('over-voltage protection trip(s)', self.protection_events),
                ('commands_ignored', self.commands_ignored),
                ('model_refusals', self.model_refusals),
                ('commands_unidentified', self.commands_unidentified),
                ('duplicate_answers', self.duplicate_answers),
                ('commands_clipped', self.commands_clipped),
                ('loads_refused', self.loads_refused),
                ('safe_stops', self.safe_stops),
                ('watchdog_trips', self.watchdog_trips),
                ('safe_blocks', self.safe_blocks),
                ('blocks_late', self.blocks_late)) if value)
            self._update_status()
            self.status.publish()
            self.get_logger().info(
                f'run complete: {self._blocks.block} blocks, {sim:g} s sim in {wall:.2f} s wall '
                f'(real-time factor {sim / max(wall, 1e-9):.2g}), {self.timeouts} timeout(s)'
                + (f', {counts}' if counts else ''))

    def _publish_block(self, out, first: int, last: int) -> None:
        fs = self._clock_cfg.sample_rate
        t = out.truth
        truth = self._msg_truth
        truth.last_index = last
        truth.displacement = t.displacement
        truth.strain = t.strain
        truth.force = t.force
        truth.capacitance = t.capacitance
        truth.charge = t.charge
        truth.energy = t.energy
        truth.voltage_p = t.voltage_p
        truth.header.stamp = stamp_of(last, fs, self._offset_ns)
        self._pub_truth.publish(truth)
        stamp = stamp_of(first, fs, self._offset_ns)
        for pub, block, data in ((self._pub_voltage, self._msg_voltage, out.voltage),
                                 (self._pub_current, self._msg_current, out.current)):
            block.header.stamp = stamp
            block.first_index = first
            # float64[] is an array.array('d'): filled from the samples' bytes, not per value
            block.data = array.array('d', np.asarray(data, dtype=np.float64).tobytes())
            pub.publish(block)

    @property
    def finished(self) -> bool:
        """True once the configured duration has been simulated."""
        return self._blocks.finished

    @property
    def exit_requested(self) -> bool:
        """
        True once the run is complete, ``exit_when_done`` is true and every subscriber has
        acknowledged the last blocks (or ``DELIVERY_TIMEOUT`` has passed): ``run_node`` then
        ends the process with status 0. Says so once when it turns true.
        """
        if not (self._exit_when_done and self._finished_at is not None):
            return False
        if self._exit_said:
            return True
        pubs = (self._pub_clock, self._pub_truth, self._pub_voltage, self._pub_current)
        delivered = all(pub.wait_for_all_acked(Duration(seconds=0)) for pub in pubs)
        if not delivered and time.monotonic() - self._finished_at < DELIVERY_TIMEOUT:
            return False
        self._exit_said = True
        self.get_logger().info(
            ('the last blocks are delivered' if delivered else
             f'a subscriber has not acknowledged the last blocks within {DELIVERY_TIMEOUT:g} s')
            + ': exiting (exit_when_done; false keeps the bench up after its run)')
        return True


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(BenchNode, args))
