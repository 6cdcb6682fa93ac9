"""The bench node's ROS-free parts: who may command, the block step, the pacing, the loop."""

from types import SimpleNamespace

from de_node_common.codes import MODE_POWER
from de_node_common.codes import SAFE_LAST_INDEX

from de_hw_sim.bench_loop import BenchLoop
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_step import BenchStep
from de_hw_sim.command_arbiter import ACCEPTED
from de_hw_sim.command_arbiter import CommandArbiter
from de_hw_sim.command_arbiter import DUPLICATE
from de_hw_sim.command_arbiter import NOT_COMMANDER
from de_hw_sim.command_arbiter import PENDING_TIMEOUT
from de_hw_sim.driver import ModelDriver
from de_hw_sim.lockstep import BlockClockConfig
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.pacing import RealtimePacing
from de_hw_sim.watchdog import HOLD
from de_hw_sim.watchdog import LOOK_AGAIN
from de_hw_sim.watchdog import TRIP

N = 32  # samples per block


class Log:
    """A logger that keeps (level, line) pairs."""

    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda text, **kwargs: self.lines.append((level, text))

    def said(self, part):
        return [text for _, text in self.lines if part in text]


def command(last_index, voltage=100.0, **fields):
    return SimpleNamespace(last_index=last_index, voltage=voltage, mode=fields.get('mode', 0),
                           power=fields.get('power', 0),
                           peak_current=fields.get('peak_current', 0.0))


# -- who may command ---------------------------------------------------------------------------

def arbiter(commander=None, names=None):
    names = {} if names is None else names
    return CommandArbiter(commander, N, lambda: dict(names), Log()), names


def test_the_first_node_heard_claims_the_bench_and_every_other_is_counted_once_warned():
    judge, _ = arbiter()
    assert judge.judge(N - 1, '/ctl', b'a', N) == ACCEPTED
    assert judge.commander == '/ctl' and judge._log.said('the first node heard')
    for _ in range(3):
        assert judge.judge(N - 1, '/rogue', b'r', N) == NOT_COMMANDER
    assert judge.commands_ignored == 3 and len(judge._log.said('/rogue ignored')) == 1


def test_a_named_commander_refuses_the_first_node_heard():
    judge, _ = arbiter('/act1/pi_controller')
    assert judge.judge(N - 1, '/act1/rogue', b'r', N) == NOT_COMMANDER
    assert judge.judge(N - 1, '/act1/pi_controller', b'c', N) == ACCEPTED


def test_one_answer_per_block_and_none_to_an_older_one():
    judge, _ = arbiter('/ctl')
    assert judge.judge(2 * N - 1, '/ctl', b'c', 2 * N) == ACCEPTED
    assert judge.judge(2 * N - 1, '/ctl', b'c', 2 * N) == DUPLICATE
    assert judge.judge(N - 1, '/ctl', b'c', 2 * N) == DUPLICATE  # older than the last answered
    assert judge.judge(17, '/ctl', b'c', 2 * N) == ACCEPTED  # answers no block: taken
    assert judge.judge(SAFE_LAST_INDEX, '/ctl', b'c', 2 * N) == ACCEPTED
    assert judge.duplicate_answers == 2


def test_a_publisher_the_graph_cannot_name_is_held_then_dropped():
    judge, names = arbiter('/ctl')
    assert judge.route(b'x', 'first', now=0.0) is None and judge.pending
    names[b'x'] = '/ctl'  # the graph names it: the held command goes on, in order
    assert judge.route(b'x', 'second', now=0.1) is None  # behind the held one
    assert judge.flush(now=0.2) == [('first', '/ctl', b'x'), ('second', '/ctl', b'x')]
    assert judge.route(b'x', 'third', now=0.3) == '/ctl'
    assert judge.route(b'y', 'unnamed', now=1.0) is None
    assert judge.flush(now=1.0 + PENDING_TIMEOUT + 0.1) == [] and not judge.pending
    assert judge.commands_unidentified == 1


def test_the_commander_leaving_the_graph_is_said_once():
    judge, names = arbiter('/ctl', {b'c': '/ctl'})
    assert not judge.commander_left()
    del names[b'c']
    assert judge.commander_left() and not judge.commander_left()


# -- the block step ------------------------------------------------------------------------------

def step(transducer='rc', power_stage='ideal', rated_voltage=5000.0):
    model = make_bench_model(transducer, power_stage, sample_rate=1024.0, seed=0,
                             options=ModelOptions())
    watchdog = RealtimePacing(N / 1024.0, 0.0).watchdog
    return BenchStep(ModelDriver(model, rated_voltage), watchdog, block_size=N,
                     rated_voltage=rated_voltage, unmeasured=frozenset(
                         {'displacement', 'strain', 'force'}), name=transducer, log=Log())


def test_a_command_beyond_the_rating_is_clipped_and_counted():
    s = step(rated_voltage=2000.0)
    s.on_command(command(N - 1, voltage=-1.0e6), '/ctl', now=0.0)
    assert s.command == Command(voltage=-2000.0) and s.commands_clipped == 1
    assert s.compute(0).voltage.min() >= -2000.0


def test_a_load_outside_the_models_range_is_refused_and_the_last_one_kept():
    s = step('tube', 'hva', rated_voltage=2000.0)
    assert s.on_load(0.5) and not s.on_load(float('nan')) and not s.on_load(1.0e9)
    assert s.load_force == 0.5 and s.loads_refused == 2


def test_a_command_the_model_refuses_gives_0_V_and_no_load_instead():
    s = step('tube', 'hva', rated_voltage=2000.0)
    s.on_command(command(N - 1, mode=MODE_POWER, power=1, peak_current=4.0), '/ctl', now=0.0)
    out = s.compute(0)
    assert out is not None and s.model_refusals == 1 and s.command == Command()


def test_the_third_lockstep_timeout_in_a_row_commands_0_V_and_a_command_releases_it():
    s = step()
    s.on_command(command(N - 1, voltage=1500.0), '/ctl', now=0.0)
    for block in (1, 2):
        s.on_lockstep_timeout(block, 1.0, 3)
        assert not s.safe and s.command.voltage == 1500.0
    s.on_lockstep_timeout(3, 1.0, 3)
    assert s.safe and s.command.voltage == 0.0 and (s.timeouts, s.safe_stops) == (3, 1)
    s.on_command(command(4 * N - 1, voltage=1500.0), '/ctl', now=1.0)
    assert not s.safe and s.command.voltage == 1500.0


def test_the_safe_output_runs_blocks_until_the_terminal_is_near_0_V():
    s = step()
    s.on_command(command(N - 1, voltage=1000.0), '/ctl', now=0.0)
    s.compute(0)
    s.to_safe_output()
    blocks = list(s.blocks_until_safe('stopping', level=50.0, most=50))
    assert s.output_safe and 1 <= len(blocks) < 50
    assert abs(blocks[-1][1].voltage.mean()) <= 50.0


# -- real-time pacing ----------------------------------------------------------------------------

def test_a_tick_says_how_many_blocks_are_due_and_counts_the_late_ones():
    period = N / 1024.0
    pacing = RealtimePacing(period, 0.0)
    pacing.start(10.0)
    pacing.watchdog.heard(10.0 + 3.4 * period)
    assert pacing.tick(10.0 + 3.5 * period, block=1) == (HOLD, 3)  # blocks 1, 2, 3 due
    for block in (1, 2, 3):
        pacing.count_late(10.0 + 3.5 * period, block)
    assert pacing.blocks_late == 2  # 1 and 2 more than a period after their due time


def test_a_late_tick_of_a_silent_commander_looks_again_before_it_trips():
    period = N / 1024.0
    pacing = RealtimePacing(period, 0.0)
    pacing.start(0.0)
    assert pacing.tick(3.0 * period, block=1) == (LOOK_AGAIN, 0)
    assert pacing.tick(3.0 * period + pacing.watchdog.grace, block=1)[0] == TRIP


def test_a_paced_block_judged_a_period_after_its_read_is_late():
    pacing = RealtimePacing(0.01, 0.0)
    pacing.start(0.0)
    pacing.count_late_read(now=0.0205, read_at=0.01)
    pacing.count_late_read(now=0.015, read_at=0.01)
    assert pacing.blocks_late == 1


# -- the block loop ------------------------------------------------------------------------------

class Sink:
    def __init__(self):
        self.clock, self.blocks = [], []

    def publish_clock(self, index):
        self.clock.append(index)

    def publish_block(self, out, first, last):
        self.blocks.append((first, last, float(out.voltage[0])))


def test_lockstep_steps_on_the_answer_to_the_last_block_only():
    s = step()
    sink, status = Sink(), []
    judge, _ = arbiter('/ctl')
    loop = BenchLoop(s, judge, RealtimePacing(N / 1024.0, 0.0),
                     BlockClockConfig(sample_rate=1024.0, block_size=N, duration=3 * N / 1024.0),
                     sink, Log(), publish_status=lambda: status.append(1), lockstep=True,
                     timeout=1.0, safe_after=3)
    loop.started = True
    loop.next_block()
    loop.on_command(command(10, voltage=300.0), '/ctl', b'c')  # answers no block: no step
    assert len(sink.blocks) == 1 and s.command.voltage == 300.0
    loop.on_command(command(N - 1, voltage=700.0), '/ctl', b'c')
    loop.on_command(command(2 * N - 1, voltage=900.0), '/ctl', b'c')
    assert [b[:2] for b in sink.blocks] == [(0, N - 1), (N, 2 * N - 1), (2 * N, 3 * N - 1)]
    assert sink.clock == [N, 2 * N, 3 * N] and [b[2] for b in sink.blocks] == [0.0, 700.0, 900.0]
    assert loop.finished and status == [1] and loop._log.said('run complete: 3 blocks')
    assert loop.health()['blocks'] == 3


def test_the_health_carries_the_refusals_only_once_there_are_some():
    judge, _ = arbiter('/ctl')
    loop = BenchLoop(step(), judge, RealtimePacing(N / 1024.0, 0.0), BlockClockConfig(),
                     Sink(), Log(), publish_status=lambda: None, lockstep=True,
                     timeout=1.0, safe_after=3)
    judge.judge(N - 1, '/rogue', b'r', N)
    assert loop.health()['commands_ignored'] == 1
    assert set(loop.health()) - {'commands_ignored'} == {'blocks', 'blocks_late', 'watchdog_trips', 'safe_blocks',
                                  'lost_blocks', 'lockstep_timeouts', 'safe_stops'}


def test_a_clean_stop_takes_its_trip_and_safe_blocks_out_of_the_fallbacks():
    from de_hw_sim.bench_loop import CleanStops

    stops = CleanStops()
    raw = {'blocks': 100, 'watchdog_trips': 1, 'safe_blocks': 4, 'safe_stops': 0,
           'lockstep_timeouts': 0, 'blocks_late': 2}
    assert stops.report(raw) == raw  # no stop yet: as counted
    stops.begin(raw)  # the commander's safe command: the trip before it stays counted
    during = {**raw, 'blocks': 160, 'watchdog_trips': 2, 'safe_blocks': 58, 'blocks_late': 3}
    assert stops.report(during) == {**raw, 'blocks': 160, 'blocks_late': 3,
                                    'stopped_blocks': 60}
    stops.begin(during)  # the bench's own stop during it changes nothing
    stops.end(during)  # a command again: a trip after it is a fall-back
    later = {**during, 'blocks': 200, 'watchdog_trips': 3, 'safe_blocks': 70}
    assert stops.report(later) == {**later, 'watchdog_trips': 2, 'safe_blocks': 16,
                                   'stopped_blocks': 60}


def test_the_benchs_own_stop_reports_its_zero_volt_blocks_as_stopped():
    s = step()
    judge, _ = arbiter('/ctl')
    loop = BenchLoop(s, judge, RealtimePacing(N / 1024.0, 0.0),
                     BlockClockConfig(sample_rate=1024.0, block_size=N, duration=1.0),
                     Sink(), Log(), publish_status=lambda: None, lockstep=False,
                     timeout=1.0, safe_after=3)
    loop.started = True
    loop.on_command(command(N - 1, voltage=800.0), '/ctl', b'c')
    for _ in range(3):
        loop.next_block()
    blocks, _ = loop.to_safe_output('SIGINT')
    health = loop.health()
    assert blocks >= 1 and s.safe_blocks == blocks  # the step counts them under 0 V ...
    assert health['safe_blocks'] == 0 and health['stopped_blocks'] == blocks  # ... not a fall-back
