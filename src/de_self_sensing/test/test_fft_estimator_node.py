"""The fft_estimator node: one strain per block, valid capacitance, refusals, held estimates."""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
import numpy as np
import pytest
from rclpy.parameter import Parameter

from de_node_common.params import NodeParameterError
from de_node_common.qos import DATA_QOS
from de_self_sensing.fft_estimator_node import FftEstimatorNode
from support.rigs import ProbeRig
from support.rigs import rig_factory

pytestmark = pytest.mark.ros

FS, C_TRUE, R_SERIES = 1024.0, 620e-12, 200e3
# A linear model z = 1e-4 m * (C - 620 pF) / 10 pF: z = 0 at C_TRUE.
MODEL = [Parameter('model_coefficients', value=[0.0, 1e-4, 0.0, 0.0]),
         Parameter('model_capacitance_ref', value=C_TRUE),
         Parameter('model_capacitance_scale', value=10e-12)]


def rc_block(k: int, n: int = 32, probe: float = 100.0):
    """Voltage and current of a series RC under 1 kV + a 32 Hz probe, samples k .. k+n-1."""
    t = (k + np.arange(n)) / FS
    w = 2 * np.pi * 32.0
    z = R_SERIES + 1 / (1j * w * C_TRUE)
    v = 1000.0 + probe * np.sin(w * t)
    i = np.imag(probe / z * np.exp(1j * w * t))
    return v, i


class Rig(ProbeRig):
    """The node under test and a probe node that feeds blocks and collects outputs."""

    def __init__(self, graph, ns, overrides=()):
        super().__init__(graph, ns, FftEstimatorNode, overrides)
        self.strain = self.collect(StrainEstimate, 'strain', DATA_QOS)
        self.cap = self.collect(CapacitanceEstimate, 'capacitance', DATA_QOS)
        self.pub_v = self.probe.create_publisher(SampleBlock, 'voltage', DATA_QOS)
        self.pub_i = self.probe.create_publisher(SampleBlock, 'current', DATA_QOS)

    def send(self, k, v, i, current_first=False):
        stamp_ns = round(k * 1e9 / FS)
        msgs = []
        for data, pub in ((v, self.pub_v), (i, self.pub_i)):
            m = SampleBlock(first_index=k, sample_rate=FS, data=list(map(float, data)))
            m.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
            msgs.append((pub, m))
        for pub, m in (reversed(msgs) if current_first else msgs):
            pub.publish(m)


rig = rig_factory(Rig)


def test_one_strain_per_block_from_the_first_block_on(rig, spin_until):
    r = rig(MODEL)
    assert spin_until(r.executor, lambda: r.pub_i.get_subscription_count() > 0)
    for b in range(6):
        r.send(32 * b, *rc_block(32 * b), current_first=(b % 2 == 1))
        assert spin_until(r.executor, lambda: len(r.strain) == b + 1)
    assert [m.last_index for m in r.strain] == [31 + 32 * b for b in range(6)]
    last = r.strain[-1]
    assert last.header.stamp.nanosec == round(191 * 1e9 / FS)
    assert abs(last.capacitance / C_TRUE - 1.0) < 2e-3
    assert abs(last.displacement) < 1e-4 * 2e-3 * C_TRUE / 10e-12
    assert math.isclose(last.strain, last.displacement / 0.110)
    assert math.isnan(last.strain_rate) and last.covariance.tolist() == []
    assert spin_until(r.executor, lambda: len(r.cap) == 6)
    assert all(abs(m.resistance / R_SERIES - 1) < 0.05 for m in r.cap)


def three_estimates_held_for_0_1_s(rig, spin_until):
    """A node with max_hold 0.1 s that has published the strain of blocks 0, 1 and 2."""
    r = rig(MODEL + [Parameter('max_hold', value=0.1)])
    assert spin_until(r.executor, lambda: r.pub_i.get_subscription_count() > 0)
    for b in range(3):
        r.send(32 * b, *rc_block(32 * b))
    assert spin_until(r.executor, lambda: len(r.strain) == 3)
    return r


def test_missing_probe_holds_then_stops(rig, spin_until):
    r = three_estimates_held_for_0_1_s(rig, spin_until)
    for b in range(3, 10):  # the probe is gone: 7 blocks = 0.22 s > max_hold
        r.send(32 * b, *rc_block(32 * b, probe=0.0))
    spin_until(r.executor, lambda: False, timeout=0.5)
    # Held for 0.1 s (3 blocks of 31.25 ms), then nothing: never a NaN displacement.
    assert len(r.strain) == 6
    assert all(m.capacitance == r.strain[2].capacitance for m in r.strain[3:])
    assert all(math.isfinite(m.displacement) for m in r.strain)
    assert spin_until(r.executor, lambda: len(r.cap) == 3)


def test_without_a_model_only_capacitance(rig, spin_until):
    r = rig()
    assert spin_until(r.executor, lambda: r.pub_i.get_subscription_count() > 0)
    r.send(0, *rc_block(0))
    assert spin_until(r.executor, lambda: len(r.cap) == 1)
    assert r.probe.count_publishers('strain') == 0


@pytest.mark.parametrize('overrides, match', [
    ([Parameter('window', value=16)], 'window must hold at least one probe period'),
    ([Parameter('probe_frequency', value=600.0)], 'probe_frequency must be in'),
    ([Parameter('hop', value=128)], 'hop must be <= window'),
    ([Parameter('estimator', value='fast')], 'estimator must be one of'),
    (MODEL[1:] + [Parameter('model_coefficients', value=[math.nan])], 'finite'),
])
def test_bad_parameters_are_refused_with_the_reason(ros_context, namespace, overrides, match):
    with pytest.raises(NodeParameterError, match=match):
        FftEstimatorNode(context=ros_context, namespace=namespace,
                         parameter_overrides=overrides)


@pytest.mark.parametrize('bad, counter', [
    ('nan', 'no_estimate'), ('rate', 'block_dropped'), ('length', 'block_dropped'),
    ('empty', 'block_dropped')])
def test_bad_blocks_are_counted_and_never_give_a_nan(rig, spin_until, bad, counter):
    r = rig(MODEL)
    assert spin_until(r.executor, lambda: r.pub_i.get_subscription_count() > 0)
    r.send(0, *rc_block(0))
    assert spin_until(r.executor, lambda: len(r.strain) == 1)
    v, i = rc_block(32)
    if bad == 'nan':
        v[5] = math.nan
    elif bad == 'length':
        i = i[:-1]
    elif bad == 'empty':
        v, i = v[:0], i[:0]
    if bad == 'rate':
        m = SampleBlock(first_index=32, sample_rate=2048.0, data=list(v))
        r.pub_v.publish(m)
    else:
        r.send(32, v, i)
    assert spin_until(r.executor, lambda: r.node.status.counts.get(counter, 0) >= 1)
    r.send(64, *rc_block(64))  # the stream goes on: estimates are finite again
    assert spin_until(r.executor, lambda: any(m.last_index == 95 for m in r.strain))
    assert all(math.isfinite(m.displacement) for m in r.strain)


def test_a_block_stamped_far_ahead_cannot_stretch_max_hold(rig, spin_until):
    r = three_estimates_held_for_0_1_s(rig, spin_until)

    far = round(96 * 1e9 / FS) + 10**14  # block 3, valid samples, stamped 1e5 s ahead
    for topic, data in zip(('voltage', 'current'), rc_block(96)):
        m = SampleBlock(first_index=96, sample_rate=FS, data=list(map(float, data)))
        m.header.stamp = Time(sec=far // 10**9, nanosec=far % 10**9)
        (r.pub_v if topic == 'voltage' else r.pub_i).publish(m)
    spin_until(r.executor, lambda: False, timeout=0.2)
    for b in range(4, 12):  # then the probe is gone
        r.send(32 * b, *rc_block(32 * b, probe=0.0))
    spin_until(r.executor, lambda: False, timeout=0.5)
    # refused block 3 is neither published nor held: block 2's estimate is held for max_hold
    # (blocks 4 and 5: 62.5 and 93.75 ms after it), then nothing
    assert [m.last_index for m in r.strain] == [31, 63, 95, 159, 191]
    assert all(m.header.stamp.sec == 0 for m in r.strain)
    assert all(m.capacitance == r.strain[2].capacitance for m in r.strain[3:])
    assert r.node.status.counts['stamp_refused'] == 1


def test_estimates_too_seldom_to_control_are_warned_of(ros_context, namespace, capfd):
    # was: window = hop = 2048 (one estimate every 2 s at 1024 Hz) accepted without a word
    node = FftEstimatorNode(context=ros_context, namespace=namespace, parameter_overrides=[
        Parameter('window', value=2048), Parameter('hop', value=2048),
        Parameter('max_hold', value=5.0)])
    node.destroy_node()
    assert 'one estimate every 2 s' in capfd.readouterr().err
