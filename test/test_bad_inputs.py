"""
Bad input into a running closed loop is refused, said and counted, and the loop goes on.

The tube loop (bench tube/hva in lockstep, fft_estimator with a sensing model, pi_controller)
runs in this process; a probe node injects, between blocks, each bad input of the list below on
the loop's own topics or as a live parameter change. After each one: the refusal is visible
(the counter named for the case, and no other refusal counter, moved; or the parameter
service's reason), the loop has answered further blocks, and no NaN has reached ``strain`` or
``command``. The counters are the nodes' counts on ``/diagnostics`` and the bench's refused loads.
The constructor-time refusals (bad windows, probe frequencies, shapes, ...) are in the node
tests; the tools' in their CLI tests.
"""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from de_controllers.pi_controller_node import PiControllerNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.qos import DATA_QOS
from de_node_common.qos import SETPOINT_QOS
from de_self_sensing.fft_estimator_node import FftEstimatorNode

pytestmark = pytest.mark.ros

# A linear sensing model around the tube's rest capacitance (0.6 mm per 20 pF).
MODEL = [Parameter('model_coefficients', value=[2.8e-4, 3.0e-4, 0.0, 0.0]),
         Parameter('model_capacitance_ref', value=628e-12),
         Parameter('model_capacitance_scale', value=10e-12)]
FUTURE = 10**9 * 10**9  # 1e9 s, in ns
INJECTED = 10**6  # indices of injected measurements start this far beyond the live stream

SETPOINTS = [  # (id, quantity, value, stamp ns or None = now)
    ('setpoint-nan', Setpoint.DISPLACEMENT, math.nan, None),
    ('setpoint-plus-inf', Setpoint.DISPLACEMENT, math.inf, None),
    ('setpoint-minus-inf', Setpoint.DISPLACEMENT, -math.inf, None),
    ('setpoint-above-range', Setpoint.DISPLACEMENT, 1.0, None),
    ('setpoint-below-range', Setpoint.DISPLACEMENT, -1e-3, None),
    ('setpoint-energy-quantity', Setpoint.ENERGY, 1e-3, None),
    ('setpoint-voltage-quantity', Setpoint.VOLTAGE, 1000.0, None),
    ('setpoint-force-quantity', Setpoint.FORCE, 1.0, None),
    ('setpoint-unknown-quantity', 7, 0.3e-3, None),
    ('setpoint-stamp-far-future', Setpoint.DISPLACEMENT, 0.4e-3, FUTURE),
]
ORPHANS = 70  # voltage blocks without a partner: more than the estimator keeps waiting
# case -> the estimator's counters it moves (and no other counter of the loop moves). The
# injected blocks lie far from the live stream (INJECTED) and carry stamp 0 unless a case
# gives them a plausible one: such a block is refused by the block guard, by its stamp (0 lies
# behind the stream) and by its last index, before its samples are looked at. The orphans
# come last: those left waiting are dropped one by one as live blocks arrive, later.
BLOCKS = {
    'block-empty': {'estimator.block_dropped': 1},
    'block-wrong-rate': {'estimator.block_dropped': 1},
    'block-nan-samples': {'estimator.stamp_refused': 1, 'estimator.index_refused': 1},
    'block-inf-samples': {'estimator.stamp_refused': 1, 'estimator.index_refused': 1},
    'block-length-mismatch': {'estimator.block_dropped': 1},
    'block-index-far-ahead': {'estimator.index_refused': 1},  # a plausible stamp
    'block-index-repeated': {'estimator.index_refused': 1},  # a plausible stamp
    'block-stamp-far-future': {'estimator.stamp_refused': 1},  # a plausible index
    'block-orphan-voltage': {'estimator.block_dropped': ORPHANS - 64},  # at least
}
# Why each block case is refused, as the estimator's diagnostics say last.
BLOCK_REASONS = {'block-empty': 'empty block', 'block-wrong-rate': 'sample rate',
                 'block-length-mismatch': 'differ in length', 'block-index-far-ahead': 'ahead',
                 'block-index-repeated': 'behind', 'block-stamp-far-future': 'ahead',
                 'block-orphan-voltage': 'no current partner'}
PARAMETERS = [  # (id, node, name, value, reason fragment)
    ('param-kp-negative', 'pi', 'kp', -1.0, 'kp'),
    ('param-output-min-above-max', 'pi', 'output_min', 5000.0, 'output_min'),
    ('param-anti-windup-unknown', 'pi', 'anti_windup', 'maybe', 'anti_windup'),
    ('param-ki-wrong-type', 'pi', 'ki', 'fast', 'ki'),
    ('param-lockstep-timeout-zero', 'bench', 'lockstep_timeout', 0.0, 'lockstep_timeout'),
    ('param-bench-sample-rate-live', 'bench', 'sample_rate', 2048.0, 'sample_rate'),
    ('param-estimator-window-live', 'estimator', 'window', 16, 'window'),
]
OTHER = {  # case -> the counters it moves
    # the value refused, the output held (and the live estimates it overtook refused by
    # their stamps: see the test)
    'measurement-nan-strain': {'pi.output_held': 1},
    'load-nan': {'bench.loads_refused': 1},
    'load-inf': {'bench.loads_refused': 1},
    'measurement-stamp-far-future': {'pi.stamp_refused': 1},
}
BLOCK_NS = 31_250_000  # the loop's block period (32 samples at 1024 Hz), ns


class Loop:
    """The running loop and a probe that injects and watches."""

    def __init__(self, ctx, ns):
        self.bench = BenchNode(context=ctx, namespace=ns, parameter_overrides=[
            Parameter('transducer', value='tube'), Parameter('power_stage', value='hva'),
            Parameter('duration', value=600.0), Parameter('lockstep_timeout', value=0.2)])
        self.estimator = FftEstimatorNode(context=ctx, namespace=ns, parameter_overrides=MODEL)
        self.pi = PiControllerNode(context=ctx, namespace=ns)
        self.probe = Node('probe', context=ctx, namespace=ns)
        self.strain, self.commands = [], []
        self.probe.create_subscription(StrainEstimate, 'strain', self.strain.append, DATA_QOS)
        self.probe.create_subscription(ActuatorCommand, 'command', self.commands.append,
                                       DATA_QOS)
        self.pub_sp = self.probe.create_publisher(Setpoint, 'setpoint', SETPOINT_QOS)
        self.pub_v = self.probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)
        self.pub_i = self.probe.create_publisher(SampleBlock, 'current', DATA_QOS)
        # injected estimates come from the estimator node: the PI takes strain from it only
        self.pub_strain = self.estimator.create_publisher(StrainEstimate, 'strain', DATA_QOS)
        self.pub_load = self.probe.create_publisher(Float64, 'load', DATA_QOS)
        self.executor = SingleThreadedExecutor(context=ctx)
        for n in (self.bench, self.estimator, self.pi, self.probe):
            self.executor.add_node(n)

    def nodes(self, key):
        return {'pi': self.pi, 'bench': self.bench, 'estimator': self.estimator}[key]

    def close(self):
        self.executor.shutdown()
        for n in (self.probe, self.pi, self.estimator, self.bench):
            n.destroy_node()


@pytest.fixture(scope='module')
def loop():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    rig = Loop(ctx, '/bad_inputs')
    yield rig
    rig.close()
    rclpy.try_shutdown(context=ctx)


def spin_blocks(loop, n, timeout=20.0):
    """Spin until the loop has answered ``n`` more blocks; True if it did."""
    import time
    target = len(loop.commands) + n
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and len(loop.commands) < target:
        loop.executor.spin_once(timeout_sec=0.01)
    return len(loop.commands) >= target


def now_ns(loop):
    s = loop.strain[-1].header.stamp
    return s.sec * 10**9 + s.nanosec


def counters(loop):
    """Every refusal counter of the loop: the nodes' reported counts, the bench's refused loads."""
    out = {f'{key}.{name}': n for key in ('pi', 'estimator')
           for name, n in loop.nodes(key).status.counts.items()}
    out['bench.loads_refused'] = loop.bench.loads_refused
    return out


def moved(before, after):
    """The counters that changed, by how much."""
    return {k: after.get(k, 0) - before.get(k, 0) for k in sorted({*before, *after})
            if after.get(k, 0) != before.get(k, 0)}


def assert_loop_healthy(loop):
    assert spin_blocks(loop, 8), 'the loop stopped answering blocks'
    # (the probe hears its own injected estimates too: those are beyond INJECTED)
    assert all(math.isfinite(m.displacement) for m in loop.strain if m.last_index < INJECTED)
    assert all(math.isfinite(m.voltage) and 0.0 <= m.voltage <= 2000.0 for m in loop.commands)


@pytest.fixture(scope='module')
def started(loop):
    sp = Setpoint(quantity=Setpoint.DISPLACEMENT, value=0.3e-3)
    loop.pub_sp.publish(sp)
    assert spin_blocks(loop, 32, timeout=30.0)
    return loop


@pytest.mark.parametrize('case', SETPOINTS, ids=[c[0] for c in SETPOINTS])
def test_bad_setpoint_is_refused(started, case):
    loop = started
    _, quantity, value, stamp = case
    before = loop.pi.loop.setpoints.rejected
    counts = counters(loop)
    msg = Setpoint(quantity=quantity, value=value)
    ns = now_ns(loop) if stamp is None else stamp
    msg.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
    loop.pub_sp.publish(msg)
    assert spin_blocks(loop, 4)
    assert loop.pi.loop.setpoints.rejected == before + 1
    assert loop.pi.loop.setpoints.current.value == 0.3e-3  # the valid one stays in force
    assert moved(counts, counters(loop)) == {'pi.setpoint_refused': 1}
    assert_loop_healthy(loop)


def _block(first, data, rate=1024.0):
    m = SampleBlock(first_index=first, sample_rate=rate, data=[float(x) for x in data])
    return m


def _stamped(block, ns):
    block.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
    return block


@pytest.mark.parametrize('case', BLOCKS)
def test_bad_measurement_block_is_dropped_or_repaired(started, case):
    loop = started
    counts = counters(loop)
    nxt = loop.strain[-1].last_index + 1 + INJECTED  # far from the bench's own stream
    # half a block after a live block start and 4 blocks on: no live block's index, and
    # within the guard's 1 s (1024 samples) of the live stream
    near = loop.strain[-1].last_index + 1 + 16 + 4 * 32
    plausible_ns = now_ns(loop) + 5 * BLOCK_NS  # within the guard's 1 s of the live stream
    good = np.full(32, 1000.0)
    if case == 'block-empty':
        loop.pub_v.publish(_block(nxt, []))
    elif case == 'block-wrong-rate':
        loop.pub_v.publish(_block(nxt, good, rate=2048.0))
    elif case in ('block-nan-samples', 'block-inf-samples'):
        bad = good.copy()
        bad[3] = math.nan if case == 'block-nan-samples' else math.inf
        loop.pub_v.publish(_block(nxt, bad))
        loop.pub_i.publish(_block(nxt, np.zeros(32)))
    elif case == 'block-length-mismatch':
        loop.pub_v.publish(_block(nxt, good))
        loop.pub_i.publish(_block(nxt, np.zeros(31)))
    elif case == 'block-orphan-voltage':
        for k in range(ORPHANS):
            loop.pub_v.publish(_block(nxt + 32 * k, good))
            for _ in range(3):
                loop.executor.spin_once(timeout_sec=0.005)
    elif case == 'block-index-far-ahead':
        loop.pub_v.publish(_stamped(_block(nxt, good), plausible_ns))
        loop.pub_i.publish(_stamped(_block(nxt, np.zeros(32)), plausible_ns))
    elif case == 'block-stamp-far-future':  # valid samples, the block's end 1e5 s ahead
        far = now_ns(loop) + 10**14
        loop.pub_v.publish(_stamped(_block(near, good), far))
        loop.pub_i.publish(_stamped(_block(near, np.zeros(32)), far))
    else:  # an index the estimator has already had
        old = loop.strain[-1].last_index - 63
        loop.pub_v.publish(_stamped(_block(old, good), plausible_ns))
        loop.pub_i.publish(_stamped(_block(old, np.zeros(32)), plausible_ns))
    assert spin_blocks(loop, 6)
    changed = moved(counts, counters(loop))
    if case == 'block-orphan-voltage':  # bounded: the oldest dropped
        pairer = loop.estimator.pairer
        assert pairer.waiting('voltage') <= pairer.max_unpaired
        assert set(changed) == {'estimator.block_dropped'}, changed
        assert changed['estimator.block_dropped'] >= ORPHANS - pairer.max_unpaired
    else:
        assert changed == BLOCKS[case]
    if case in BLOCK_REASONS:
        assert BLOCK_REASONS[case] in loop.estimator.status.last, loop.estimator.status.last
    if case == 'block-stamp-far-future':
        # nothing downstream got its stamp: the live strain goes on at the loop's time
        assert all(m.header.stamp.sec < 10**4 for m in loop.strain if m.last_index < INJECTED)
    assert_loop_healthy(loop)


@pytest.mark.parametrize('case', PARAMETERS, ids=[c[0] for c in PARAMETERS])
def test_bad_live_parameter_is_refused_with_its_name(started, case):
    loop = started
    _, key, name, value, fragment = case
    node = loop.nodes(key)
    old = node.get_parameter(name).value
    result = node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    # our validators name the parameter; rclpy's own type check says which types
    assert fragment in result.reason or 'type' in result.reason, result.reason
    assert node.get_parameter(name).value == old
    assert_loop_healthy(loop)


@pytest.mark.parametrize('case', OTHER)
def test_other_bad_input_is_refused(started, case):
    loop = started
    counts = counters(loop)
    if case == 'measurement-nan-strain':
        held = loop.pi.held
        last = loop.strain[-1]
        msg = StrainEstimate(last_index=INJECTED + last.last_index, displacement=math.nan,
                             strain=math.nan)
        # a plausible stamp (2.5 blocks on: newer than any the PI may have answered already)
        # so that the value, not the stamp, is what gets refused
        ns = now_ns(loop) + 5 * BLOCK_NS // 2
        msg.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        loop.pub_strain.publish(msg)
        assert spin_blocks(loop, 4)
        assert loop.pi.held == held + 1
    elif case == 'measurement-stamp-far-future':
        # one estimate stamped 1e5 s ahead must not freeze the PI
        accepted = loop.pi.loop.gate.stamps.accepted
        last = loop.strain[-1]
        msg = StrainEstimate(last_index=INJECTED + last.last_index,
                             displacement=last.displacement, strain=last.strain)
        far = now_ns(loop) + 10**14
        msg.header.stamp = Time(sec=far // 10**9, nanosec=far % 10**9)
        loop.pub_strain.publish(msg)
        assert spin_blocks(loop, 8)  # 8 commands: its answer (held output) and 7 live ones
        assert loop.pi.loop.gate.stamps.accepted >= accepted + 7  # the live estimates are controlled
        assert loop.pi.loop.gate.stamps.last < 10**13
    else:
        before = loop.bench._load_force
        loop.pub_load.publish(Float64(data=math.nan if case == 'load-nan' else math.inf))
        assert spin_blocks(loop, 4)
        assert loop.bench._load_force == before
    # the estimator's counters aside: orphans left waiting are still being dropped
    changed = moved(counts, counters(loop))
    if case == 'measurement-nan-strain':
        # its stamp lies 2.5 blocks on: the live estimates it overtook (at most two) are
        # refused by their stamps, as any estimate older than one accepted
        assert changed.pop('pi.stamp_refused', 0) <= 2, changed
    assert {k: n for k, n in changed.items() if not k.startswith('estimator.')} == OTHER[case]
    assert_loop_healthy(loop)
