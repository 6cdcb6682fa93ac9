"""
The ``conform`` node: drives a running bench through the script of docs/DRIVER.md and records what
it sees (:mod:`de_bringup.conformance.observation`).

Every ``voltage`` block is answered with a VOLTAGE command ending at its last sample. Phases (fixed
block counts, fractions of the rating): ``baseline`` 20 %, ``step`` 50 %, ``clip`` 150 %,
``commander`` 35 % against an intruder at 10 %, ``silence``, and with a stop command ``resume`` 30
% and ``shutdown``. Ratings and timeouts: the parameters of the namespace's ``bench``.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import math
import subprocess
import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_node_common.codes import MODE_VOLTAGE
from de_node_common.qos import CLOCK_QOS
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.stamps import stamp_ns
from de_node_common.topics import CLOCK
from de_node_common.topics import COMMAND
from de_node_common.topics import CURRENT
from de_node_common.topics import TRUTH
from de_node_common.topics import VOLTAGE
import numpy as np
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg

from de_bringup.conformance import obligations as ob
from de_bringup.conformance import observation as seen

BENCH_PARAMETERS = ('transducer', 'power_stage', 'lockstep', 'lockstep_timeout',
                    'safe_after_timeouts', 'command_timeout', 'rated_voltage', 'rated_energy',
                    'probe_frequency', 'probe_amplitude', 'commander')
INTRUDER_PERIOD = 0.01  # s between two intruder commands
LOCKSTEP_ANSWER_DELAY = 0.02  # s: conform's answers in the commander phase, lockstep
PHASE_WALL_TIMEOUT = 20.0  # s wall: a phase that gets no block for this long ends the run
STOP_WAIT = 3.0  # s after the stop command for the bench's publishers to leave
MIN_PHASE_BLOCKS = seen.SETTLE_BLOCKS + 4


class ConformanceError(Exception):
    """The run could not be made (no bench, a bench that stopped): one line."""


@dataclasses.dataclass
class Settings:
    """What the command line sets (see de_conform --help)."""

    namespace: str = ''
    rated_voltage: float | None = None
    rated_energy: float | None = None
    probe: seen.ProbeSine | None = None
    watchdog_limit: float | None = None
    stop_command: str | None = None
    duration_per_phase: float = 1.0
    wait: float = 10.0


class ProbeNode(Node):
    """The ``conform`` node: records blocks and truth, answers blocks with a command."""

    def __init__(self, namespace: str, context: Context | None = None) -> None:
        super().__init__('conform', namespace=namespace or None, context=context)
        self.obs = seen.Observation()
        self.level: float | None = None  # conform's command, V; None: silent
        self.delay = 0.0  # s before answering a block
        self._due: list[tuple[float, int]] = []  # (time, last_index) of delayed answers
        self.latest_last_index: int | None = None
        self.unanswered: int | None = None  # last_index of the newest block not answered
        self.on_block: Callable[[seen.Block], None] | None = None
        self.sub_voltage = self.create_subscription(
            SampleBlock, VOLTAGE, self._on_voltage, SAMPLE_INPUT_QOS)
        self.create_subscription(SampleBlock, CURRENT, self._on_current, SAMPLE_INPUT_QOS)
        self.create_subscription(BenchTruth, TRUTH, self._on_truth, SAMPLE_INPUT_QOS)
        self.clock_messages = 0
        self.create_subscription(ClockMsg, CLOCK, self._on_clock, CLOCK_QOS, raw=True)
        self.pub = None  # created once the bench's topics are there (a bench starts on it)
        self._msg = ActuatorCommand(mode=MODE_VOLTAGE)
        self._timer = self.create_timer(0.002, self._on_timer)  # delayed answers only
        self._timer.cancel()

    def answer_late(self, delay: float) -> None:
        """Answer each block ``delay`` s after it came (0: at once)."""
        self.delay = delay
        if delay > 0.0:
            self._timer.reset()
        else:
            self._timer.cancel()
            self._due.clear()

    def start_commanding(self) -> None:
        self.pub = self.create_publisher(ActuatorCommand, COMMAND, DATA_QOS)

    @staticmethod
    def _block(msg: SampleBlock) -> seen.Block:
        return seen.Block(first_index=msg.first_index, stamp_ns=stamp_ns(msg.header.stamp),
                        sample_rate=msg.sample_rate, data=np.array(msg.data, dtype=float),
                        received=time.monotonic())

    def _on_voltage(self, msg: SampleBlock) -> None:
        block = self._block(msg)
        self.obs.voltage.append(block)
        if not len(block.data):
            return
        self.latest_last_index = block.last_index
        self.unanswered = block.last_index
        if self.level is not None and self.pub is not None:
            if self.delay > 0.0:
                self._due.append((block.received + self.delay, block.last_index))
            else:
                self.send(block.last_index)
        if self.on_block is not None:
            self.on_block(block)

    def _on_current(self, msg: SampleBlock) -> None:
        self.obs.current.append(self._block(msg))

    def _on_truth(self, msg: BenchTruth) -> None:
        self.obs.truth.append(seen.Truth(
            last_index=msg.last_index, received=time.monotonic(),
            fields={f: getattr(msg, f) for f in seen.TRUTH_FIELDS}))

    def _on_clock(self, _raw: bytes) -> None:
        self.clock_messages += 1

    def _on_timer(self) -> None:
        now = time.monotonic()
        while self._due and self._due[0][0] <= now:
            _, last_index = self._due.pop(0)
            if self.level is not None:
                self.send(last_index)

    def send(self, last_index: int) -> None:
        if last_index == self.unanswered:
            self.unanswered = None
        self._msg.last_index = last_index
        self._msg.voltage = float(self.level)
        self.pub.publish(self._msg)
        self.obs.sent.append(seen.Sent(time=time.monotonic(), voltage=self.level,
                                     last_index=last_index))


class IntruderNode(Node):
    """``conform_intruder``: a second commander, answering the newest block every 10 ms."""

    def __init__(self, namespace: str, probe: ProbeNode, voltage: float,
                 context: Context | None = None) -> None:
        super().__init__('conform_intruder', namespace=namespace or None, context=context)
        self._probe = probe
        self._pub = self.create_publisher(ActuatorCommand, COMMAND, DATA_QOS)
        self._msg = ActuatorCommand(mode=MODE_VOLTAGE, voltage=voltage)
        self.create_timer(INTRUDER_PERIOD, self._on_timer)

    def _on_clock(self, _raw: bytes) -> None:
        self.clock_messages += 1

    def _on_timer(self) -> None:
        if self._probe.latest_last_index is not None:
            self._msg.last_index = self._probe.latest_last_index
            self._pub.publish(self._msg)


def _wait(executor, future, deadline: float) -> bool:
    """Spin until ``future`` is done; False at ``deadline``."""
    while not future.done():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.05)
    return True


def read_bench_parameters(node: Node, executor, timeout: float = 3.0) -> dict | None:
    """The parameters of the node ``bench`` in the probe's namespace, or None without one."""
    client = AsyncParameterClient(node, 'bench')
    try:
        deadline = time.monotonic() + timeout
        while not client.services_are_ready():
            if time.monotonic() > deadline:
                return None
            executor.spin_once(timeout_sec=0.05)
        # a get of a name the node has not declared answers nothing at all: list them first
        listed = client.list_parameters(list(BENCH_PARAMETERS), depth=1)
        if not _wait(executor, listed, deadline + timeout):
            return None
        names = [n for n in BENCH_PARAMETERS if n in set(listed.result().result.names)]
        future = client.get_parameters(names)
        if not _wait(executor, future, deadline + timeout):
            return None
        values = [parameter_value_to_python(v) for v in future.result().values]
        return {n: v for n, v in zip(names, values) if v is not None}
    finally:
        for name in dir(client):
            service = getattr(client, name)
            if name.endswith('_client') and hasattr(service, 'destroy'):
                node.destroy_client(service)


class Session:
    """One conformance run against the bench in ``settings.namespace``."""

    def __init__(self, settings: Settings, say: Callable[[str], None],
                 context: Context | None = None) -> None:
        self.settings = settings
        self.say = say
        self.context = context
        self.probe = ProbeNode(settings.namespace, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.probe)
        self.params: dict | None = None
        self.probe_why_not = ''

    def close(self) -> None:
        self.executor.shutdown()
        self.probe.destroy_node()

    # -- discovery -------------------------------------------------------------------------
    def _resolved(self, topic: str) -> str:
        return self.probe.resolve_topic_name(topic)

    def wait_for_bench(self) -> None:
        """Wait for voltage, current, truth publishers and a command subscriber."""
        wanted = {VOLTAGE: 'publisher', CURRENT: 'publisher', TRUTH: 'publisher',
                  COMMAND: 'subscriber'}
        count = {'publisher': self.probe.count_publishers,
                 'subscriber': self.probe.count_subscribers}
        deadline = time.monotonic() + self.settings.wait
        while True:
            missing = [t for t, kind in wanted.items() if not count[kind](self._resolved(t))]
            matched = self.probe.sub_voltage.get_publisher_count() > 0
            if not missing and matched:
                return
            if time.monotonic() > deadline:
                ns = self.settings.namespace or '/'
                what = (', '.join(f'{self._resolved(t)} ({wanted[t]})' for t in missing)
                        or f'{self._resolved(VOLTAGE)} (not matched)')
                raise ConformanceError(
                    f'no bench in namespace {ns} within {self.settings.wait:g} s: missing {what}')
            self.executor.spin_once(timeout_sec=0.05)

    def read_graph(self) -> None:
        """Topic types and QoS of the bench's endpoints."""
        obs = self.probe.obs
        names = dict(self.probe.get_topic_names_and_types())
        for topic in (VOLTAGE, CURRENT, TRUTH):
            full = self._resolved(topic)
            obs.topic_types[topic] = list(names.get(full, []))
            obs.reliable[topic] = [
                info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                for info in self.probe.get_publishers_info_by_topic(full)]
        subs = self.probe.get_subscriptions_info_by_topic(self._resolved(COMMAND))
        subs = [s for s in subs if s.node_name not in ('conform', 'conform_intruder')]
        obs.command_subscribed = sorted({s.topic_type for s in subs})
        obs.reliable['command (subscription)'] = [
            s.qos_profile.reliability == ReliabilityPolicy.RELIABLE for s in subs]

    def configure(self) -> None:
        """Ratings, probe and watchdog limit from the command line, else the bench node."""
        s, obs = self.settings, self.probe.obs
        self.params = read_bench_parameters(self.probe, self.executor)
        p = self.params or {}
        if self.params is not None:
            self.say(f'de_conform: bench node found: {p.get("transducer", "?")}/'
                     f'{p.get("power_stage", "?")}, parameters read')
        if s.rated_voltage is not None:
            obs.rated_voltage, obs.rated_voltage_source = s.rated_voltage, '--rated-voltage'
        elif p.get('rated_voltage'):
            obs.rated_voltage, obs.rated_voltage_source = float(p['rated_voltage']), 'bench'
        obs.rated_energy = s.rated_energy if s.rated_energy is not None else p.get('rated_energy')
        if s.probe is not None:
            obs.probe = s.probe
        elif p.get('transducer') == 'tube' and p.get('probe_amplitude', 0.0) > 0.0:
            obs.probe = seen.ProbeSine(float(p['probe_frequency']), float(p['probe_amplitude']))
        else:
            self.probe_why_not = ('bench transducer ' + p['transducer'] if 'transducer' in p
                                  else 'no --probe')
        if p.get('commander') not in (None, '', 'conform') and not p['commander'].endswith(
                '/conform'):
            raise ConformanceError(
                f'the bench takes commands from {p["commander"]} only (parameter commander): '
                'start it without commander, or with commander:=conform')

    # -- the script ------------------------------------------------------------------------
    def _spin_until(self, done: Callable[[], bool], what: str) -> None:
        """Spin until ``done()``; a bench silent for PHASE_WALL_TIMEOUT ends the run."""
        seen, last = len(self.probe.obs.voltage), time.monotonic()
        while not done():
            self.executor.spin_once(timeout_sec=0.002)
            now = time.monotonic()
            if len(self.probe.obs.voltage) != seen:
                seen, last = len(self.probe.obs.voltage), now
            elif now - last > PHASE_WALL_TIMEOUT:
                raise ConformanceError(f'the bench published no block for '
                                       f'{PHASE_WALL_TIMEOUT:g} s during {what}')

    def _phase(self, name: str, voltage: float | None, blocks: int) -> seen.Phase:
        """Command ``voltage`` (None: nothing) for ``blocks`` blocks; the phase's record."""
        probe = self.probe
        before = len(probe.obs.voltage)
        start_sent = len(probe.obs.sent)
        phase = seen.Phase(name=name, voltage=voltage if voltage is not None else math.nan,
                         first_index=0, start=time.monotonic())
        probe.obs.phases[name] = phase
        probe.level = voltage
        if voltage is not None and probe.unanswered is not None:
            probe.send(probe.unanswered)  # the block a lockstep bench waits on
        self._spin_until(lambda: len(probe.obs.voltage) - before >= blocks, name)
        phase.end = time.monotonic()
        sent = probe.obs.sent[start_sent:]
        phase.first_index = sent[0].last_index + 1 if sent else (
            probe.obs.voltage[before].first_index if len(probe.obs.voltage) > before else 0)
        return phase

    def run(self) -> list[ob.Row]:
        s, probe, obs = self.settings, self.probe, self.probe.obs
        self.say(f'de_conform: waiting for the bench in {s.namespace or "/"} '
                 f'(up to {s.wait:g} s)')
        self.wait_for_bench()
        self.read_graph()
        self.configure()
        scale = obs.scale
        probe.level = seen.BASELINE_LEVEL * scale
        probe.start_commanding()
        self._spin_until(lambda: len(obs.voltage) >= 1, 'start')
        # lockstep: the bench node's parameter, else /clock heard while its first blocks came
        # (/clock is global: another rig's lockstep bench on the domain publishes it too)
        self._spin_until(lambda: len(obs.voltage) >= 3, 'start')
        if 'lockstep' in (self.params or {}):
            obs.lockstep = bool(self.params['lockstep'])
        else:
            obs.lockstep = probe.clock_messages > 0
        first = obs.voltage[-1]
        n = len(first.data)
        fs = first.sample_rate
        period = n / fs
        blocks = max(MIN_PHASE_BLOCKS, math.ceil(s.duration_per_phase * fs / n))
        if obs.probe is not None:  # two probe periods after settling, for the fit
            blocks = max(blocks, MIN_PHASE_BLOCKS + math.ceil(2 * fs / obs.probe.frequency / n))
        obs.watchdog_limit, obs.watchdog_limit_source = ob.watchdog_limit(
            obs.lockstep, period, self.params, s.watchdog_limit)
        self.say(f'de_conform: {"lockstep" if obs.lockstep else "real-time"} bench, '
                 f'{fs:g} Hz, {n} samples per block; rated '
                 + (f'{obs.rated_voltage:g} V ({obs.rated_voltage_source})'
                    if obs.rated_voltage else f'unknown (levels of {scale:g} V)')
                 + (f'; probe {obs.probe.frequency:g} Hz {obs.probe.amplitude:g} V'
                    if obs.probe else '') + f'; {blocks} blocks per phase')
        script = [('baseline', seen.BASELINE_LEVEL), ('step', seen.STEP_LEVEL)]
        if obs.rated_voltage is not None:
            script.append(('clip', seen.CLIP_LEVEL))
        for name, fraction in script:
            self.say(f'de_conform: {name}: {fraction * scale:g} V')
            self._phase(name, fraction * scale, blocks)
        self._commander_phase(scale, blocks)
        self._silence_phase(scale, n)
        if s.stop_command:
            self.say(f'de_conform: resume: {seen.SHUTDOWN_LEVEL * scale:g} V')
            self._phase('resume', seen.SHUTDOWN_LEVEL * scale, blocks)
            self._shutdown_phase(scale)
        probe.level = None
        return ob.judge_all(obs, self.probe_why_not)

    def _commander_phase(self, scale: float, blocks: int) -> None:
        probe = self.probe
        voltage, intruder_v = seen.COMMANDER_LEVEL * scale, seen.INTRUDER_LEVEL * scale
        self.say(f'de_conform: commander: conform {voltage:g} V, conform_intruder '
                 f'{intruder_v:g} V')
        intruder = IntruderNode(self.settings.namespace, probe, intruder_v, context=self.context)
        self.executor.add_node(intruder)
        probe.answer_late(LOCKSTEP_ANSWER_DELAY if probe.obs.lockstep else 0.0)
        try:
            self._phase('commander', voltage, blocks)
        finally:
            probe.answer_late(0.0)
            self.executor.remove_node(intruder)
            intruder.destroy_node()

    def _silence_phase(self, scale: float, n: int) -> None:
        """No command until the terminal is safe (and two blocks more) or past the limit."""
        probe, obs = self.probe, self.probe.obs
        limit = obs.watchdog_limit
        self.say(f'de_conform: silence: no command (limit {limit:.3g} s, '
                 f'{obs.watchdog_limit_source})')
        phase = seen.Phase('silence', math.nan, first_index=obs.voltage[-1].last_index + 1,
                         start=time.monotonic())
        obs.phases['silence'] = phase
        probe.level = None
        safe = ob.SAFE_FRACTION * scale
        deadline = phase.start + limit + max(0.5, 0.5 * limit)
        state = {'safe_at': None}

        def done() -> bool:
            now = time.monotonic()
            if state['safe_at'] is None:
                recent = obs.voltage[-8:]
                if recent and recent[-1].received > phase.start:
                    if abs(seen.levels(recent, obs.probe)[-1]) <= safe:
                        state['safe_at'] = len(obs.voltage)
            elif obs.lockstep or len(obs.voltage) >= state['safe_at'] + 2:
                return True
            return now > deadline

        self._spin_until(done, 'silence')
        phase.end = time.monotonic()

    def _shutdown_phase(self, scale: float) -> None:
        probe = self.probe
        command = self.settings.stop_command
        self.say(f'de_conform: shutdown: {command}')
        started = time.monotonic()
        probe.obs.phases['shutdown'] = seen.Phase('shutdown', seen.SHUTDOWN_LEVEL * scale,
                                                first_index=0, start=started)
        proc = subprocess.Popen(command, shell=True)
        topic = self._resolved(VOLTAGE)
        end = None
        while True:
            self.executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if end is None and proc.poll() is not None:
                end = now + STOP_WAIT
            if end is not None and (now > end or probe.count_publishers(topic) == 0):
                break
            if end is None and now - started > 30.0:
                proc.kill()
                proc.wait()
        gone = probe.count_publishers(topic) == 0
        probe.obs.phases['shutdown'].end = time.monotonic()
        probe.obs.shutdown = seen.Shutdown(command, started, proc.returncode, gone)
