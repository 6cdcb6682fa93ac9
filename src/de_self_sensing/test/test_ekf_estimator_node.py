"""The ekf_estimator node: pairing, one estimate per block, stamps, parameters, bad input."""

import math

from builtin_interfaces.msg import Time
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import StrainEstimate
import numpy as np
import pytest
from rclpy.exceptions import InvalidParameterValueException
from rclpy.parameter import Parameter

from de_node_common.qos import DATA_QOS
from de_models import stack as mat
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.charge_state_ekf import ChargeStateEkf
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_estimator_node import EkfEstimatorNode
from de_models.stack import StackParameters
from support.rigs import ProbeRig
from support.rigs import rig_factory

pytestmark = pytest.mark.ros

FS = 20000.0
N = 20  # samples per block
V0 = 2000.0  # V across C_p, the stack charged and at rest


class Rig(ProbeRig):
    """The node under test, a probe that feeds it blocks and records its estimates."""

    def __init__(self, graph, namespace, **params):
        super().__init__(graph, namespace, EkfEstimatorNode, **params)
        self.got = self.collect(StrainEstimate, 'strain', DATA_QOS)
        self.pub = {t: self.probe.create_publisher(SampleBlock, t, DATA_QOS)
                    for t in ('voltage', 'current')}
        self.pub_truth = self.probe.create_publisher(BenchTruth, 'truth', DATA_QOS)

    def connect(self, spin_until, topics=('voltage', 'current')):
        assert spin_until(self.executor, lambda: all(
            self.pub[t].get_subscription_count() > 0 for t in topics))
        assert spin_until(self.executor, lambda: self.probe.count_publishers('strain') > 0)

    def send(self, topic, first, data, sample_rate=FS):
        block = SampleBlock(first_index=first, sample_rate=sample_rate,
                            data=[float(x) for x in data])
        ns = round(first * 1e9 / FS)
        block.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        self.pub[topic].publish(block)


rig = rig_factory(Rig)


def held_charge_blocks(n_blocks, seed=0):
    """Voltage and current of the charged stack at rest: leakage current, 2 V noise."""
    prm = StackParameters()
    eps0, q0 = mat.rest_state(V0, prm)
    rng = np.random.default_rng(seed)
    i = np.full(n_blocks * N, q0 / prm.tau_p)  # replaces the leakage (stack Eq. 10)
    v = V0 + prm.r_s * i + 2.0 * rng.standard_normal(i.size)
    return eps0, v.reshape(n_blocks, N), i.reshape(n_blocks, N)


def stamp_s(msg):
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_one_estimate_per_block_with_last_index_and_stamp(rig, spin_until):
    r = rig(initial_voltage=V0)
    r.connect(spin_until)
    eps0, v, i = held_charge_blocks(30)
    for k in range(30):
        # either partner may come first
        order = ('voltage', 'current') if k % 2 else ('current', 'voltage')
        for topic in order:
            r.send(topic, k * N, v[k] if topic == 'voltage' else i[k])
        assert spin_until(r.executor, lambda: len(r.got) == k + 1)
    assert [m.last_index for m in r.got] == [k * N + N - 1 for k in range(30)]
    for k, m in enumerate(r.got):
        assert stamp_s(m) == pytest.approx((k * N + N - 1) / FS, abs=1e-9)
    last = r.got[-1]
    assert len(last.covariance) == 16
    np.testing.assert_allclose(np.reshape(last.covariance, (4, 4)),
                               np.reshape(last.covariance, (4, 4)).T, rtol=1e-9, atol=1e-30)
    # at rest at 2 kV: the strain stays where it started; the field energy of the charge on
    # C_p = 6 nF / (1 - eps)^1.85 (stack Eq. 7, 11)
    assert last.strain == pytest.approx(eps0, abs=1e-3)
    assert last.displacement == pytest.approx(last.strain * 9.6e-3, rel=1e-12)
    c_p = 6e-9 / (1.0 - last.strain) ** 1.85
    assert last.energy == pytest.approx(last.charge ** 2 / (2.0 * c_p), rel=1e-9)
    assert last.energy == pytest.approx(0.5 * c_p * 2000.0 ** 2, rel=2e-3)  # U = C v^2 / 2
    assert r.node.refused == 0 and r.node.gaps == 0


def test_bad_blocks_are_answered_with_the_held_estimate(rig, spin_until):
    r = rig(initial_voltage=V0)
    r.connect(spin_until)
    eps0, v, i = held_charge_blocks(6)
    r.send('voltage', 0, v[0])
    r.send('current', 0, i[0])
    assert spin_until(r.executor, lambda: len(r.got) == 1)
    good = r.got[0]
    bad = v[1].copy()
    bad[3] = math.nan
    cases = [  # (voltage, current, sample rate of the current)
        (bad, i[1], FS),  # NaN sample
        (v[2][:-1], i[2], FS),  # mismatched lengths
        (v[3], i[3], 10000.0),  # not the configured sample rate
    ]
    for k, (vk, ik, fs) in enumerate(cases, start=1):
        r.send('voltage', k * N, vk)
        r.send('current', k * N, ik, sample_rate=fs)
        assert spin_until(r.executor, lambda: len(r.got) == k + 1)
    assert r.node.refused == 3
    for m in r.got[1:]:
        assert (m.strain, m.energy, m.charge) == (good.strain, good.energy, good.charge)
    assert [m.last_index for m in r.got] == [19, 39, 59, 79]
    # an empty block cannot be answered; the filter goes on with the next good block
    r.send('voltage', 80, [])
    r.send('current', 80, [])
    spin_until(r.executor, lambda: False, timeout=0.3)
    assert len(r.got) == 4
    r.send('current', 80, i[4])
    r.send('voltage', 80, v[4])
    assert spin_until(r.executor, lambda: len(r.got) == 5)
    assert r.got[-1].last_index == 99 and math.isfinite(r.got[-1].strain)
    assert list(r.got[-1].covariance) != list(good.covariance)  # the filter ran again
    # a gap is counted and the filter continues
    r.send('current', 200, i[5])
    r.send('voltage', 200, v[5])
    assert spin_until(r.executor, lambda: len(r.got) == 6)
    assert r.node.gaps == 1 and r.got[-1].last_index == 219


def test_uncharged_stack_publishes_finite_predictions(rig, spin_until):
    r = rig()
    r.connect(spin_until)
    rng = np.random.default_rng(1)
    for k in range(5):
        r.send('voltage', k * N, 2.0 * rng.standard_normal(N))
        r.send('current', k * N, np.zeros(N))
    assert spin_until(r.executor, lambda: len(r.got) == 5)
    assert all(math.isfinite(m.strain) and math.isfinite(m.energy)
               and math.isfinite(m.displacement) for m in r.got)
    assert r.node.unobservable == 5  # q_p = 0 < q_p,min: predicted, not corrected (stack Eq. 15)


def test_sensor_feedback_uses_the_laser_strain(rig, spin_until):
    r = rig(feedback='sensor', initial_voltage=V0)
    r.connect(spin_until, topics=('current',))
    assert spin_until(r.executor, lambda: r.pub_truth.get_subscription_count() > 0)
    _, _, i = held_charge_blocks(3)
    for k, eps in enumerate((0.010, 0.012, 0.015)):
        truth = BenchTruth(last_index=k * N + N - 1, strain=eps, displacement=eps * 9.6e-3)
        if k == 1:  # current before truth once
            r.send('current', k * N, i[k])
            r.pub_truth.publish(truth)
        else:
            r.pub_truth.publish(truth)
            r.send('current', k * N, i[k])
        assert spin_until(r.executor, lambda: len(r.got) == k + 1)
    assert [m.strain for m in r.got] == [0.010, 0.012, 0.015]
    assert [m.last_index for m in r.got] == [19, 39, 59]
    assert all(len(m.covariance) == 0 for m in r.got)


@pytest.mark.parametrize('params, match', [
    ({'implementation': 'fast'}, 'implementation'),
    ({'feedback': 'laser'}, 'feedback'),
    ({'estimator_variant': 'kalman'}, 'estimator_variant must be one of paper, charge_state'),
    ({'estimator_variant': 'charge_state', 'implementation': 'unrolled'}, 'implementation'),
    ({'estimator_variant': 'charge_state', 'feedback': 'sensor'}, 'feedback estimate'),
])
def test_bad_choices_are_refused_at_start(ros_context, namespace, params, match):
    with pytest.raises(ValueError, match=match):
        EkfEstimatorNode(context=ros_context, namespace=namespace,
                         parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_out_of_range_parameter_is_refused_at_start(ros_context, namespace):
    with pytest.raises(InvalidParameterValueException, match='measurement_noise'):
        EkfEstimatorNode(context=ros_context, namespace=namespace,
                         parameter_overrides=[Parameter('measurement_noise', value=-1.0)])


def test_live_parameter_changes_are_validated(ros_context, namespace):
    node = EkfEstimatorNode(context=ros_context, namespace=namespace)
    try:
        ok = node.set_parameters([Parameter('zeta_high', value=0.5)])[0]
        assert ok.successful and node._ekf.config.zeta_high == 0.5
        res = node.set_parameters([Parameter('zeta_low', value=2.0)])[0]
        assert not res.successful and 'zeta_low' in res.reason
        res = node.set_parameters([Parameter('sample_rate', value=10000.0)])[0]
        assert not res.successful and 'read-only' in res.reason
        res = node.set_parameters([Parameter('min_charge', value=-1e-6)])[0]
        assert not res.successful
        assert node._ekf.config.min_charge == 0.3e-6
    finally:
        node.destroy_node()


# Table 1 of the stack paper (001_ecc4d4a109eb0710.txt) as printed, in SI units; kappa from
# the text after stack Eq. (7), N = 192 layers from Section 5.2.
TABLE_1 = {'youngs_modulus': 1.08e6, 'eta_e': 490.0, 'e1': 155e3, 'eta1': 1.7e3,
           'volume': 1.4e-6, 'mass': 0.5e-3, 'z0': 9.6e-3, 'tau_p': 24.0, 'c_p0': 6e-9,
           'r_s': 135e3, 'kappa': 1.85, 'n_layers': 192}


def test_material_parameters_default_to_table_1(ros_context, namespace):
    node = EkfEstimatorNode(context=ros_context, namespace=namespace)
    try:
        declared = {name: node.get_parameter(name).value for name in TABLE_1}
        assert declared == pytest.approx(TABLE_1, rel=1e-12)
        assert node._ekf.params == StackParameters(**TABLE_1)  # and the filter runs on them
    finally:
        node.destroy_node()


def test_material_parameters_reach_the_filter(rig, spin_until):
    # a tube-like model: 0.62 nF, kappa 6.3, z_0 110 mm (displacement = strain z_0)
    prm = {'c_p0': 0.62e-9, 'kappa': 6.3, 'z0': 0.110, 'youngs_modulus': 4.0e5,
           'eta_e': 5.0e4, 'e1': 1.0e5, 'eta1': 1.0e6, 'volume': 1.0e-6, 'mass': 2.0,
           'tau_p': 620.0, 'r_s': 2.0e5, 'n_layers': 1}
    r = rig(sample_rate=1024.0, min_charge=1.0e-8, **prm)
    assert r.node._ekf.params == StackParameters(
        youngs_modulus=4.0e5, eta_e=5.0e4, e1=1.0e5, eta1=1.0e6, volume=1.0e-6, mass=2.0,
        z0=0.110, tau_p=620.0, c_p0=0.62e-9, r_s=2.0e5, kappa=6.3, n_layers=1)
    r.connect(spin_until)
    # leakage current only, uncharged: the estimate is finite, displacement = strain z_0
    r.send('voltage', 0, np.zeros(32), sample_rate=1024.0)
    r.send('current', 0, np.zeros(32), sample_rate=1024.0)
    assert spin_until(r.executor, lambda: len(r.got) == 1)
    m = r.got[0]
    assert m.displacement == pytest.approx(m.strain * 0.110, rel=1e-12, abs=1e-18)
    assert m.capacitance == pytest.approx(float(mat.capacitance(m.strain, r.node._params)))


@pytest.mark.parametrize('name, value', [
    ('youngs_modulus', 0.0), ('c_p0', -6e-9), ('kappa', math.nan), ('r_s', -1.0),
    ('eta_e', -1.0), ('mass', math.inf), ('n_layers', 0), ('z0', 0.0),
])
def test_bad_material_parameter_is_refused_with_its_name(ros_context, namespace, name, value):
    with pytest.raises(ValueError, match=f'parameter {name} '):
        EkfEstimatorNode(context=ros_context, namespace=namespace,
                         parameter_overrides=[Parameter(name, value=value)])


def test_material_parameters_are_read_only(ros_context, namespace):
    node = EkfEstimatorNode(context=ros_context, namespace=namespace)
    try:
        res = node.set_parameters([Parameter('kappa', value=2.0)])[0]
        assert not res.successful and 'read-only' in res.reason
        assert node._params.kappa == 1.85
    finally:
        node.destroy_node()


def _send_pair(r, first, v, i, stamp_ns=None):
    """Voltage and current of one block; stamp_ns overrides the stamp of index ``first``."""
    ns = round(first * 1e9 / FS) if stamp_ns is None else stamp_ns
    for topic, data in (('voltage', v), ('current', i)):
        block = SampleBlock(first_index=first, sample_rate=FS, data=[float(x) for x in data])
        block.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        r.pub[topic].publish(block)


def test_blocks_no_rest_state_explains_are_answered_held_and_the_node_goes_on(rig, spin_until):
    # 100 V with 50 mA (-6.6 kV across C_p behind R_s) in 32-sample blocks: the
    # filter diverges, the charge check after it found no rest state and the node died of a
    # ZeroDivisionError; now each such block is answered with the held estimate, and said
    r = rig()
    r.connect(spin_until)
    for k in range(6):
        _send_pair(r, 32 * k, np.full(32, 100.0), np.full(32, 0.05))
        assert spin_until(r.executor, lambda: len(r.got) == k + 1)
    assert [m.last_index for m in r.got] == [32 * k + 31 for k in range(6)]
    assert 'no rest state gives this block' in r.node.status.last, r.node.status.last
    assert r.node.status.counts['block_answered_held'] >= 5
    # good blocks again: the node estimates from them
    _, v, i = held_charge_blocks(40)
    for k in range(40):
        _send_pair(r, 192 + N * k, v[k], i[k])
    assert spin_until(r.executor, lambda: len(r.got) == 46)


def test_a_block_stamped_far_ahead_is_refused_and_the_stream_goes_on(rig, spin_until):
    r = rig(initial_voltage=V0)
    r.connect(spin_until)
    _, v, i = held_charge_blocks(7)
    for k in range(7):
        far = round(k * N * 1e9 / FS) + 10**14 if k == 3 else None  # block 3: 1e5 s ahead
        _send_pair(r, k * N, v[k], i[k], far)
        if k != 3:
            assert spin_until(r.executor, lambda: r.got and r.got[-1].last_index == k * N + 19)
    spin_until(r.executor, lambda: False, timeout=0.2)
    # block 3 is not used and not answered: nothing downstream sees its stamp
    assert [m.last_index for m in r.got] == [19, 39, 59, 99, 119, 139]
    assert all(stamp_s(m) < 1.0 for m in r.got)
    assert r.node.status.counts['stamp_refused'] == 1
    assert r.node.gaps == 1  # its samples are missing from the charge, and that is said


def test_a_block_index_far_ahead_does_not_lock_the_stream_out(rig, spin_until):
    r = rig(initial_voltage=V0)
    r.connect(spin_until)
    _, v, i = held_charge_blocks(6)
    for k in range(3):
        _send_pair(r, k * N, v[k], i[k])
    assert spin_until(r.executor, lambda: len(r.got) == 3)
    # one block whose index lies 1e9 samples ahead, stamped like the next live block
    _send_pair(r, 10**9, v[3], i[3], stamp_ns=round(3 * N * 1e9 / FS))
    for k in range(3, 6):
        _send_pair(r, k * N, v[k], i[k])
        assert spin_until(r.executor, lambda: r.got[-1].last_index == k * N + 19)
    assert [m.last_index for m in r.got] == [19, 39, 59, 79, 99, 119]
    assert r.node.status.counts['index_refused'] == 1 and r.node.gaps == 0


def test_a_restarted_stream_is_followed_after_three_blocks(rig, spin_until):
    r = rig(initial_voltage=V0)
    r.connect(spin_until)
    _, v, i = held_charge_blocks(10)
    base = 10**6  # the old stream at sample 1e6 (50 s)
    for k in range(5):
        _send_pair(r, base + k * N, v[k], i[k])
    assert spin_until(r.executor, lambda: len(r.got) == 5)
    for k in range(5):  # the bench restarts: indices and stamps from 0 again
        _send_pair(r, k * N, v[5 + k], i[5 + k])
    assert spin_until(r.executor, lambda: len(r.got) == 8)
    spin_until(r.executor, lambda: False, timeout=0.2)
    # two refused, the third of a consistent run is the new time base
    assert [m.last_index for m in r.got[5:]] == [59, 79, 99]
    assert stamp_s(r.got[-1]) == pytest.approx(99 / FS, abs=1e-9)
    assert r.node.status.counts['stamp_resync'] == 1


# -- estimator_variant charge_state: the charge as a fifth state ---------------------

CHARGE_STATE = {'charge_state.current_noise': 4.0e-6, 'charge_state.misfit_threshold': 8.0}


def test_charge_state_variant_answers_every_block_with_its_filter(rig, spin_until, capfd):
    # non-default settings, so the equality below shows they reached the filter
    r = rig(initial_voltage=V0, estimator_variant='charge_state', **CHARGE_STATE)
    assert isinstance(r.node._ekf, ChargeStateEkf)
    start = [line for line in capfd.readouterr().err.splitlines() if 'feedback estimate' in line]
    assert len(start) == 1 and '(EKF charge_state, ' in start[0], start
    r.connect(spin_until)
    blocks = 100  # 0.1 s
    eps0, v, i = held_charge_blocks(blocks)
    i = i + 1.0e-6  # a current sensor offset: the paper's filter integrates it into the charge
    for k in range(blocks):
        r.send('voltage', k * N, v[k])
        r.send('current', k * N, i[k])
        assert spin_until(r.executor, lambda: len(r.got) == k + 1)
    assert [m.last_index for m in r.got] == [k * N + N - 1 for k in range(blocks)]
    assert r.node.refused == 0 and all(len(m.covariance) == 16 for m in r.got)
    # the same filter outside ROS on the same samples (the node's initial state: at rest, V0)
    prm = StackParameters()
    _, q0 = mat.rest_state(V0, prm)
    core = ChargeStateEkf(
        EkfConfig(sample_rate=FS, initial_charge=q0, initial_state=(eps0, 0.0, 0.0, 0.0)),
        ChargeStateConfig(current_noise=4.0e-6, threshold=8.0), prm)
    for k, m in enumerate(r.got):
        est = core.step_block(v[k], i[k])
        assert (m.strain, m.charge, m.load_force) == pytest.approx(
            (est.strain, est.charge, est.load_force), rel=1e-12, abs=1e-15)
    # at rest the charge follows the voltage more than the offset's integral (0.1 uC, which
    # the paper's filter takes in whole and reads as 0.45 % strain), and so does the strain
    last = r.got[-1]
    drift = 1.0e-6 * blocks * N / FS  # C
    assert abs(last.charge - q0) < 0.5 * drift
    assert last.strain == pytest.approx(eps0, abs=2e-3)


def test_charge_state_settings_are_read_only_and_range_checked(ros_context, namespace):
    with pytest.raises(InvalidParameterValueException, match='charge_state.zeta_settle'):
        EkfEstimatorNode(context=ros_context, namespace=namespace,
                         parameter_overrides=[Parameter('charge_state.zeta_settle', value=0.0)])
    node = EkfEstimatorNode(context=ros_context, namespace=namespace,
                            parameter_overrides=[Parameter('estimator_variant',
                                                           value='charge_state')])
    try:
        assert node._ekf.charge_config == ChargeStateConfig()  # the defaults: the replica's
        res = node.set_parameters([Parameter('charge_state.zeta_steady', value=1e-3)])[0]
        assert not res.successful and 'read-only' in res.reason
        res = node.set_parameters([Parameter('estimator_variant', value='paper')])[0]
        assert not res.successful and 'read-only' in res.reason
        # the paper's settings stay live: the filter is rebuilt around its state
        assert node.set_parameters([Parameter('zeta_high', value=0.5)])[0].successful
        assert node._ekf.config.zeta_high == 0.5 and isinstance(node._ekf, ChargeStateEkf)
    finally:
        node.destroy_node()


def test_a_rest_state_cache_holding_nan_is_named_and_solved_again(ros_context, namespace,
                                                                  tmp_path, monkeypatch,
                                                                  capfd):
    # was: the node refused to start with 'bad parameter ?: EkfConfig.initial_charge must be
    # finite', naming neither the file nor what to do
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path))
    memo = mat.rest_state_memo(1750.0, StackParameters())
    memo.write_text('nan nan\n')
    node = EkfEstimatorNode(context=ros_context, namespace=namespace,
                            parameter_overrides=[Parameter('initial_voltage', value=1750.0)])
    try:
        eps0, q0 = mat.rest_state(1750.0, StackParameters())
        assert math.isfinite(eps0) and node._ekf.config.initial_charge == q0
    finally:
        node.destroy_node()
    err = capfd.readouterr().err
    assert f"rest-state cache {memo} holds 'nan nan'" in err, err
    assert 'removed, solved again and rewritten' in err
