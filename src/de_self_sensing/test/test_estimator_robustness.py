"""
Both estimator nodes against extreme indices, huge blocks, lost samples and bad start-up values.

Stream indices and the start-up refusals: a ``first_index`` near 2^64 or far ahead of the
live stream, a block of 1e6 samples, a gap in the samples while the stack's charge moves, and
parameters that used to be accepted at start (or crashed the node) though the node cannot run
with them.
"""

import math
import os
import subprocess
import time

from builtin_interfaces.msg import Time
from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
import numpy as np
import pytest

from de_node_common.qos import DATA_QOS
from de_models import stack as mat
from de_self_sensing.ekf_estimator_node import EkfEstimatorNode
from de_self_sensing.fft_estimator_node import FftEstimatorNode
from de_models.stack import StackParameters
from support.processes import executable
from support.rigs import ProbeRig
from support.rigs import rig_factory

pytestmark = pytest.mark.ros

TOP = 2**64  # one past the largest uint64 stream index

# the tube side: a series RC under 1 kV and the 32 Hz probe, 32-sample blocks at 1024 Hz
TUBE_FS, TUBE_N, C_TRUE, R_SERIES = 1024.0, 32, 620e-12, 200e3
MODEL = {'model_coefficients': [0.0, 1e-4, 0.0, 0.0], 'model_capacitance_ref': C_TRUE,
         'model_capacitance_scale': 10e-12}

# the stack side: 20-sample blocks at 20 kHz
STACK_FS, STACK_N = 20000.0, 20
PRM = StackParameters()


def rc_block(k, n=TUBE_N):
    """Voltage and current of the series RC, samples k .. k+n-1 (absolute time k / fs)."""
    t = (k % 10**6 + np.arange(n)) / TUBE_FS  # the probe's phase does not matter here
    w = 2 * np.pi * 32.0
    z = R_SERIES + 1 / (1j * w * C_TRUE)
    return 1000.0 + 100.0 * np.sin(w * t), np.imag(100.0 / z * np.exp(1j * w * t))


def stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


class Rig(ProbeRig):
    """One estimator node, a probe that publishes blocks and collects what comes out."""

    def __init__(self, graph, namespace, node_class, fs, **params):
        super().__init__(graph, namespace, node_class, **params)
        self.fs = fs
        self.strain = self.collect(StrainEstimate, 'strain', DATA_QOS)
        self.cap = self.collect(CapacitanceEstimate, 'capacitance', DATA_QOS)
        self.pub = {t: self.probe.create_publisher(SampleBlock, t, DATA_QOS)
                    for t in ('voltage', 'current')}

    def connect(self, spin_until):
        assert spin_until(self.executor, lambda: all(
            p.get_subscription_count() > 0 for p in self.pub.values()))

    def send(self, first, v, i, t_ns):
        """One block pair: ``first`` its stream index, ``t_ns`` the stamp of its first sample."""
        for topic, data in (('voltage', v), ('current', i)):
            block = SampleBlock(first_index=first, sample_rate=self.fs,
                                data=np.asarray(data, dtype=float).tolist())
            block.header.stamp = stamp(t_ns)
            self.pub[topic].publish(block)

    def settle(self, spin_until, seconds=0.3):
        spin_until(self.executor, lambda: False, timeout=seconds)


rig = rig_factory(Rig)


def tube_ns(k):
    """The stamp of sample k of the live tube stream, ns."""
    return round(k * 1e9 / TUBE_FS)


# -- item 4: extreme indices -----------------------------------------------------------------

@pytest.mark.parametrize('far', [2**62, TOP - TUBE_N, TOP - 10])
def test_fft_one_block_far_ahead_is_refused_and_the_live_stream_goes_on(rig, spin_until, far):
    r = rig(FftEstimatorNode, TUBE_FS, **MODEL)
    r.connect(spin_until)
    for b in range(3):
        r.send(32 * b, *rc_block(32 * b), tube_ns(32 * b))
    assert spin_until(r.executor, lambda: len(r.strain) == 3)
    # one block whose index lies far ahead (or whose last index does not fit a uint64),
    # stamped like the next live block
    r.send(far, *rc_block(96), tube_ns(96))
    for b in range(3, 8):
        r.send(32 * b, *rc_block(32 * b), tube_ns(32 * b))
        assert spin_until(r.executor, lambda: r.strain[-1].last_index == 32 * b + 31)
    r.settle(spin_until)
    # every live block answered, the far one not, and the windowing never restarted: one
    # capacitance estimate per 32-sample hop
    assert [m.last_index for m in r.strain] == [32 * b + 31 for b in range(8)]
    assert [m.last_index for m in r.cap] == [32 * b + 31 for b in range(8)]
    assert r.node.status.counts['index_refused'] == 1
    assert 'stream_discontinuity' not in r.node.status.counts
    assert all(abs(m.capacitance / C_TRUE - 1) < 5e-3 for m in r.cap)


def test_fft_follows_a_stream_to_the_top_of_uint64_and_its_restart(rig, spin_until):
    r = rig(FftEstimatorNode, TUBE_FS, **MODEL)
    r.connect(spin_until)
    base = TOP - 5 * TUBE_N  # five blocks, the last ending at 2^64 - 1
    for b in range(5):
        r.send(base + 32 * b, *rc_block(32 * b), tube_ns(32 * b))
        assert spin_until(r.executor, lambda: len(r.strain) == b + 1)
    assert r.strain[-1].last_index == TOP - 1
    assert all(abs(m.capacitance / C_TRUE - 1) < 5e-3 for m in r.cap)
    r.send(TOP - 10, *rc_block(160), tube_ns(160))  # its last index would be 2^64 + 21
    r.settle(spin_until, 0.2)
    assert len(r.strain) == 5 and r.node.status.counts['index_refused'] == 1
    for b in range(5, 9):  # the bench restarts its indices, time goes on
        k = 32 * (b - 5)
        r.send(k, *rc_block(k), tube_ns(32 * b))
    assert spin_until(r.executor, lambda: len(r.strain) == 7)
    r.settle(spin_until)
    # two refused, the third of a consistent run is the new base, and answered
    assert [m.last_index for m in r.strain[5:]] == [95, 127]
    assert math.isfinite(r.strain[-1].displacement)


def stack_blocks(n_blocks, voltage, seed=0):
    """The charged stack at rest at ``voltage`` across C_p: leakage current, 2 V noise."""
    eps0, q0 = mat.rest_state(voltage, PRM)
    rng = np.random.default_rng(seed)
    i = np.full(n_blocks * STACK_N, q0 / PRM.tau_p)
    v = voltage + PRM.r_s * i + 2.0 * rng.standard_normal(i.size)
    return eps0, q0, v.reshape(n_blocks, STACK_N), i.reshape(n_blocks, STACK_N)


def stack_ns(k):
    return round(k * 1e9 / STACK_FS)


@pytest.mark.parametrize('far', [2**62, TOP - STACK_N, TOP - 10])
def test_ekf_one_block_far_ahead_is_refused_and_the_live_stream_goes_on(rig, spin_until, far):
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=2000.0)
    r.connect(spin_until)
    _, _, v, i = stack_blocks(7, 2000.0)
    for k in range(3):
        r.send(k * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
    assert spin_until(r.executor, lambda: len(r.strain) == 3)
    r.send(far, v[3], i[3], stack_ns(3 * STACK_N))
    for k in range(3, 7):
        r.send(k * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
        assert spin_until(r.executor, lambda: r.strain[-1].last_index == k * STACK_N + 19)
    r.settle(spin_until, 0.2)
    assert [m.last_index for m in r.strain] == [k * STACK_N + 19 for k in range(7)]
    assert r.node.status.counts['index_refused'] == 1 and r.node.gaps == 0


def test_ekf_follows_a_stream_to_the_top_of_uint64_and_its_restart(rig, spin_until):
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=2000.0)
    r.connect(spin_until)
    _, q0, v, i = stack_blocks(9, 2000.0)
    base = TOP - 3 * STACK_N
    for k in range(3):
        r.send(base + k * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
        assert spin_until(r.executor, lambda: len(r.strain) == k + 1)
    assert r.strain[-1].last_index == TOP - 1
    r.send(TOP - 10, v[3], i[3], stack_ns(3 * STACK_N))  # last index 2^64 + 9
    r.settle(spin_until, 0.2)
    assert len(r.strain) == 3 and r.node.status.counts['index_refused'] == 1
    for k in range(4, 9):  # the bench restarts its indices, time goes on
        r.send((k - 4) * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
    assert spin_until(r.executor, lambda: len(r.strain) == 6)
    r.settle(spin_until, 0.2)
    assert [m.last_index for m in r.strain[3:]] == [59, 79, 99]
    assert r.strain[-1].charge == pytest.approx(q0, rel=2e-3)


# -- item 5: a block of 1e6 samples --------------------------------------------------------

def test_fft_refuses_a_block_longer_than_max_block_samples(rig, spin_until):
    # max_stamp_step 3600 s: the 977 s long block's end is not refused by its stamp
    r = rig(FftEstimatorNode, TUBE_FS, max_stamp_step=3600.0, **MODEL)
    r.connect(spin_until)
    r.send(0, *rc_block(0), tube_ns(0))
    assert spin_until(r.executor, lambda: len(r.strain) == 1)
    r.send(32, *rc_block(32, 10**6), tube_ns(32))
    start = time.monotonic()
    r.send(32, *rc_block(32), tube_ns(32))  # the live block of the same samples
    assert spin_until(r.executor, lambda: len(r.strain) == 2, timeout=5.0)
    assert time.monotonic() - start < 2.0
    assert r.node.status.counts['block_too_long'] == 2  # its voltage and its current
    assert [m.last_index for m in r.strain] == [31, 63]
    assert spin_until(r.executor, lambda: len(r.cap) == 2)
    r.settle(spin_until, 0.2)
    assert [m.last_index for m in r.cap] == [31, 63]


def test_ekf_refuses_a_block_longer_than_max_block_samples(rig, spin_until):
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=2000.0, max_stamp_step=3600.0)
    r.connect(spin_until)
    _, q0, v, i = stack_blocks(3, 2000.0)
    r.send(0, v[0], i[0], stack_ns(0))
    assert spin_until(r.executor, lambda: len(r.strain) == 1)
    r.send(STACK_N, np.full(10**6, 2000.0), np.zeros(10**6), stack_ns(STACK_N))
    for k in (1, 2):
        r.send(k * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
    assert spin_until(r.executor, lambda: len(r.strain) == 3, timeout=5.0)
    r.settle(spin_until, 0.2)
    assert r.node.status.counts['block_too_long'] == 2
    assert [m.last_index for m in r.strain] == [19, 39, 59]
    assert r.strain[-1].charge == pytest.approx(q0, rel=1e-3) and r.node.gaps == 0


# -- item 6: lost samples while the charge moves -------------------------------------------

def test_ekf_reanchors_the_charge_from_the_voltage_after_lost_blocks(rig, spin_until):
    # at rest at 1.5 kV; 80 blocks (0.08 s) are lost while the flyback charges the stack to
    # 2.5 kV; after them, at rest at 2.5 kV
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=1500.0)
    r.connect(spin_until)
    _, q_low, v_low, i_low = stack_blocks(5, 1500.0)
    eps_high, q_high, v_high, i_high = stack_blocks(20, 2500.0, seed=1)
    for k in range(5):
        r.send(k * STACK_N, v_low[k], i_low[k], stack_ns(k * STACK_N))
    assert spin_until(r.executor, lambda: len(r.strain) == 5)
    assert r.strain[-1].charge == pytest.approx(q_low, rel=1e-3)
    for k in range(20):
        first = (85 + k) * STACK_N
        r.send(first, v_high[k], i_high[k], stack_ns(first))
        assert spin_until(r.executor, lambda: len(r.strain) == 6 + k)
    last = r.strain[-1]
    u_high = float(mat.energy_from_charge(q_high, eps_high, PRM))
    assert last.charge == pytest.approx(q_high, rel=5e-3)  # integrated across: q_low
    assert last.energy == pytest.approx(u_high, rel=1e-2)
    assert last.strain == pytest.approx(eps_high, abs=2e-3)
    assert r.node.gaps == 1 and r.node.status.counts['charge_reanchored'] == 1


def test_ekf_keeps_the_integrated_charge_across_a_gap_that_did_not_move_it(rig, spin_until):
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=2000.0)
    r.connect(spin_until)
    _, q0, v, i = stack_blocks(10, 2000.0)
    for k in (0, 1, 2, 3, 6, 7, 8, 9):  # two lost blocks, at rest
        r.send(k * STACK_N, v[k], i[k], stack_ns(k * STACK_N))
        assert spin_until(r.executor, lambda: r.strain and r.strain[-1].last_index == 20 * k + 19)
    assert r.node.gaps == 1 and 'charge_reanchored' not in r.node.status.counts
    assert r.strain[-1].charge == pytest.approx(q0, rel=1e-3)


def test_ekf_after_a_divergence_takes_the_charge_from_the_voltage(rig, spin_until):
    # the node believes the stack charged to 2 kV, but it is discharged (a start on the
    # wrong initial_voltage, or a discharge while blocks were lost): the integrated charge
    # cannot be right, and restarting the mechanics alone diverged again block after block
    r = rig(EkfEstimatorNode, STACK_FS, initial_voltage=2000.0)
    r.connect(spin_until)
    rng = np.random.default_rng(3)
    for k in range(12):
        r.send(k * STACK_N, 2.0 * rng.standard_normal(STACK_N), np.zeros(STACK_N),
               stack_ns(k * STACK_N))
        assert spin_until(r.executor, lambda: len(r.strain) == k + 1)
    assert r.node.divergences == 1 and r.node.status.counts['charge_reanchored'] == 1
    assert abs(r.strain[-1].charge) < 0.3e-6 and abs(r.strain[-1].energy) < 1e-5


def test_ekf_says_at_start_what_it_can_keep_up_with(ros_context, namespace):
    node = EkfEstimatorNode(context=ros_context, namespace=namespace)
    try:
        per_block, per_sample = node.cost
        # the unrolled filter is a few microseconds per sample: 20 kHz is within its reach
        assert 0.0 < per_sample < 1.0 / 20000.0 and per_block >= 0.0
    finally:
        node.destroy_node()


# -- start-up refusals -----------------------------------------------------------------------

@pytest.mark.parametrize('package, name, params, parameter', [
    ('de_self_sensing', 'fft_estimator', ['window:=1000000'], 'window'),
    ('de_self_sensing', 'fft_estimator', ['window:=1024', 'max_hold:=0.5'], 'window'),
    ('de_self_sensing', 'fft_estimator',
     ['model_coefficients:=[0.0, 0.0, 0.0, 0.0]', 'model_capacitance_ref:=6.2e-10'],
     'model_coefficients'),
    ('de_self_sensing', 'ekf_estimator', ['zeta_low:=0.5', 'zeta_high:=0.1'], 'zeta_low'),
    ('de_bringup', 'load_profile', ['initial:=.nan'], 'initial'),
])
def test_a_value_the_node_cannot_run_with_is_refused_at_start(package, name, params,
                                                              parameter):
    exe = executable(package, name)
    args = [exe, '--ros-args'] + [a for p in params for a in ('-p', p)]
    out = subprocess.run(args, capture_output=True, text=True, timeout=60,
                         env=os.environ.copy())
    # the start-up INFO lines (discovery range) may come first
    lines = [x for x in out.stderr.strip().splitlines() if not x.startswith('[INFO]')]
    assert out.returncode == 2, out.stderr
    assert 'Traceback' not in out.stderr and len(lines) == 1, out.stderr
    assert lines[0].startswith(f'{exe}: refused to start: ') and parameter in lines[0], lines[0]
