"""
The recorder's policy, without ROS: the bag's one time base, the messages held until it is
settled, the bench's ratings from the answers, and the lines that report a stopped recording.

:class:`TimeBase` is given the system and steady clocks as functions (integer ns), so a test
drives it with its own; each event returns a :class:`Step`: what to write and what to log.
"""

from __future__ import annotations

from collections.abc import Callable
import datetime
from dataclasses import dataclass
from dataclasses import field

from de_node_common import topics
from de_rosbag.writer import STORAGES

# Topics a user sends by hand before a rig runs, and the nodes' once-a-second reports: they do
# not start stamps: auto's clock_wait (a node up before the bench reports on /diagnostics).
RIG_INPUTS = (topics.SETPOINT, topics.LOAD, 'diagnostics')
STAMPS = ('auto', 'sim', 'system')
# The bench parameters a bag keeps (custom_data ``bench``, JSON): what it is and its ratings.
BENCH_INFO = ('transducer', 'power_stage', 'sample_rate', 'rated_voltage', 'rated_energy')
CLOCK_WAIT_MAX = 60.0  # s, the largest clock_wait
# The recorder's parameters (all read-only) and their descriptions.
PARAMETERS = {
    'bag': 'bag directory to create (must not exist)',
    'storage': 'storage plugin: mcap or sqlite3',
    'topics': 'topics to record, relative to the namespace unless absolute',
    'stamps': 'receive stamps: sim (latest /clock, 0 before the first), system, or auto (sim '
              'when a /clock comes, what came before held and stamped with it; system when '
              'none came within clock_wait; never both in one bag)',
    'clock_wait': 'stamps auto: s (wall) from the first message other than setpoint and load '
                  'without a /clock after which the bag is in system time, 0 .. 60',
    'segment_duration': 's of receive-stamp time per bag segment, the most a SIGKILL of the '
                        'recorder loses; 0: one storage file, lost whole by a SIGKILL',
}


def check_request(stamps: str, storage: str, wanted: list[str]) -> list[str]:
    """The topics to record, or a ValueError for unknown stamps or storage or no topic."""
    problem = (f'stamps must be auto, sim or system, got {stamps!r}' if stamps not in STAMPS
               else f'storage must be one of {sorted(STORAGES)}, got {storage!r}'
               if storage not in STORAGES
               else 'topics is empty: nothing to record' if not wanted else '')
    if problem:
        raise ValueError(problem)
    return wanted


def type_name(msg_class) -> str:
    """``pkg/msg/Name`` of a message class."""
    module = msg_class.__module__.split('.')[0]
    return f'{module}/msg/{msg_class.__name__}'


def default_bag_path() -> str:
    """``bags/run_YYYYmmdd_HHMMSS``, from the local time now."""
    return 'bags/' + datetime.datetime.now().strftime('run_%Y%m%d_%H%M%S')


def bench_node(publishers: list[tuple[str, str]]) -> str | None:
    """Of the (namespace, name) publishing ``voltage``: the full name of one named ``bench``,
    else of the first by name (a driver node); None when there is none."""
    names = sorted({(name != 'bench', namespace.rstrip('/') + '/' + name)
                    for namespace, name in publishers})
    return names[0][1] if names else None


def start_line(count: int, bag: str, storage: str, segment_duration: float,
               pending: list[str]) -> str:
    """The log line of a started recording."""
    return (f'recording {count} topic(s) into {bag} ({storage}'
            + (f', {segment_duration:g} s segments)' if segment_duration else ')')
            + (f'; waiting for publishers of {", ".join(pending)}' if pending else ''))


@dataclass
class Step:
    """What an event asks of the recorder: messages (topic, stamp ns, CDR) and log lines."""

    writes: list[tuple[str, int, bytes]] = field(default_factory=list)
    settled: str = ''  # the time base settled by this event: the bag's custom_data time_base
    info: str = ''
    warning: str = ''


class TimeBase:
    """
    The receive stamps of one bag: ``sim`` (the latest ``/clock``, 0 before the first),
    ``system``, or ``auto``: held until the first ``/clock`` (then sim) or ``clock_wait`` s of
    steady time from the first held message other than a rig input (then system).
    """

    def __init__(self, stamps: str, has_clock: bool, clock_wait: float,
                 system_now: Callable[[], int], steady_now: Callable[[], int]) -> None:
        self.sim_time_ns = 0 if stamps == 'sim' else None
        self.use_clock = stamps != 'system'
        # Without a clock among the topics (a topic typed from the graph later may be one),
        # auto is system time from the start.
        self.base: str | None = stamps if stamps != 'auto' else (
            None if has_clock else 'system')
        self.clock_wait_ns = round(clock_wait * 1e9)
        self.held: list[tuple[str, int, bytes]] = []  # (topic, system ns, data)
        self.hold_since: int | None = None  # steady ns of the first held rig output
        self._late_clock_warned = False
        self._system_now = system_now
        self._steady_now = steady_now

    def receive(self, topic: str, data: bytes, clock: int | None = None) -> Step:
        """A message; ``clock``: its sim time, ns, when it is a ``/clock`` the stamps use."""
        step = Step()
        if clock is not None:
            if self.base == 'system':  # auto settled on system time before this clock
                if not self._late_clock_warned:
                    self._late_clock_warned = True
                    step.warning = (
                        f'{topic} started after the bag settled on system time: it is '
                        'recorded, the stamps stay system time (one time base per bag; '
                        'stamps:=sim, or a larger clock_wait, stamps a lockstep run in sim time)')
            else:
                self.sim_time_ns = clock
                if self.base is None:
                    step = self.settle('sim', f'{topic} runs')
        if self.base is None:
            self.held.append((topic, self._system_now(), data))
            if self.hold_since is None and topic.rsplit('/', 1)[-1] not in RIG_INPUTS:
                self.hold_since = self._steady_now()
            return self.check_clock_wait()
        stamp = self._system_now() if self.base == 'system' else self.sim_time_ns
        step.writes.append((topic, stamp, data))
        return step

    def check_clock_wait(self) -> Step:
        """System time once ``clock_wait`` has passed without a ``/clock`` (stamps auto)."""
        if (self.base is None and self.hold_since is not None
                and self._steady_now() - self.hold_since >= self.clock_wait_ns):
            wait = self.clock_wait_ns * 1e-9
            return self.settle('system', f'no /clock within clock_wait ({wait:g} s) of the '
                                         'first message of the rig')
        return Step()

    def settle(self, base: str, why: str) -> Step:
        """Fix the time base: what was held is written, stamped in it."""
        self.base = base
        held, self.held = self.held, []
        writes = [(topic, self.sim_time_ns if base == 'sim' else system_ns, data)
                  for topic, system_ns, data in held]
        info = f'time base: {base} time ({why})' + (
            f'; {len(held)} message(s) received before it written '
            + ('at the first clock' if base == 'sim' else 'at their arrival times')
            if held else '')
        return Step(writes, base, info)


def bench_info(answers: list[list]) -> dict:
    """``BENCH_INFO`` from the values answered per name; an undeclared one is left out."""
    return {name: values[0] for name, values in zip(BENCH_INFO, answers)
            if values and values[0] is not None}


def stop_report(writer) -> str:
    """Why a :class:`de_rosbag.writer.BagWriter` stopped, and what of the bag is kept."""
    total = sum(writer.counts.values())
    until = ('' if writer.kept_end_ns is None
             else f' (stamped up to {writer.kept_end_ns * 1e-9:.3f} s)')
    where = '' if str(writer.path) in writer.stopped else f'{writer.path}: '
    kept = (f'{where}the {total} message(s) written before{until} are kept'
            + (f' in {writer.segments} closed segment(s)' if writer.segment_duration else ''))
    if writer.stop_note:
        kept += f' ({writer.stop_note}: de_bag recover {writer.path} reads them)'
    else:
        kept += ', readable, metadata.yaml written'
    return f'{writer.stopped}; {kept}'


def closed_line(writer) -> str:
    """The log line of a closed bag: its messages, segments and failed writes."""
    total = sum(writer.counts.values())
    return (f'closed {writer.path}: {total} message(s)'
            + (f' in {writer.segments} segment(s)' if writer.segment_duration else '')
            + (f', {writer.failures} failed write(s)' if writer.failures else ''))
