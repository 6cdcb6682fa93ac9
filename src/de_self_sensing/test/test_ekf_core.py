"""Tests of the stack EKF (ekf_model, ekf_filters, ekf_kernel, sensor-based), no de_hw_sim."""

import dataclasses
import math

import numpy as np
import pytest

from de_node_common import jit
from de_self_sensing import ekf_config
from de_self_sensing import ekf_filters as ekf
from de_self_sensing import ekf_model as model
from de_models import stack as mat
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.sensor_based_estimator import SensorBasedEstimator
from support.stack_sim import BLOCK
from support.stack_sim import charge_then_hold
from support.stack_sim import FS
from support.stack_sim import PRM
from support.stack_sim import Q_HOLD
from support.stack_sim import simulate

def run(filt, v, i):
    ests = [filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK]) for k in range(0, v.size, BLOCK)]
    return ests


@pytest.fixture(scope='module')
def load_step_run():
    n = int(0.3 * FS)
    t = np.arange(n) / FS
    force = np.where((t >= 0.1) & (t < 0.2), 2.0, 0.0)
    v, i, truth = simulate(charge_then_hold(n), force)
    ests = run(ekf.make_ekf(), v, i)
    return t[BLOCK - 1::BLOCK], force[BLOCK - 1::BLOCK], truth[BLOCK - 1::BLOCK], ests


@pytest.mark.parametrize('x', [(0.0, 0.0, 0.0, 0.0), (0.02, 0.3, 0.004, 5e3),
                               (-0.01, -1.0, -0.002, -2e3)])
@pytest.mark.parametrize('q', [0.0, 13e-6])
def test_jacobians_match_finite_differences(x, q):
    x = np.array(x)
    a = model.state_jacobian(x, q, PRM)
    c = model.output_jacobian(x, q, PRM)
    steps = np.array([1e-7, 1e-5, 1e-7, 1e-1])
    for j, h in enumerate(steps):
        dx = np.zeros(4)
        dx[j] = h
        fd = (model.state_derivative(x + dx, q, PRM)
              - model.state_derivative(x - dx, q, PRM)) / (2 * h)
        np.testing.assert_allclose(a[:, j], fd, rtol=1e-6, atol=1e-6 * np.abs(a).max())
        fd_out = (model.output(x + dx, q, PRM) - model.output(x - dx, q, PRM)) / (2 * h)
        assert c[0, j] == pytest.approx(fd_out, rel=1e-7, abs=1e-9)


def _trajectories(implementations):
    n = 1600
    t = np.arange(n) / FS
    v, i, _ = simulate(charge_then_hold(n, 2e-3), np.where(t > 0.05, 2.0, 0.0), seed=3)
    traj = {}
    for impl in implementations:
        filt = ekf.make_ekf(implementation=impl)
        rows = []
        for k in range(0, n, BLOCK):
            filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK])
            rows.append(np.r_[filt.state, filt.covariance.ravel()])
        traj[impl] = np.array(rows)
    return traj


def test_unrolled_and_filterpy_give_the_same_trajectory():
    traj = _trajectories(('unrolled', 'filterpy'))
    unrolled, ref = traj['unrolled'], traj['filterpy']
    scale = np.abs(ref).max(axis=0)
    assert np.max(np.abs(unrolled - ref) / scale) < 1e-12


@pytest.mark.skipif(not ekf.compiled_available(), reason='numba is not installed')
def test_the_compiled_filter_is_the_unrolled_one_and_the_reference():
    traj = _trajectories(('compiled', 'unrolled', 'filterpy'))
    # one function (ekf_kernel.run_block), compiled or run as Python: the same bits (both call
    # the C library's pow; the charge is the same multiply-add in lfilter and the kernel)
    np.testing.assert_array_equal(traj['compiled'], traj['unrolled'])
    scale = np.abs(traj['filterpy']).max(axis=0)
    assert np.max(np.abs(traj['compiled'] - traj['filterpy']) / scale) < 1e-12
    assert isinstance(ekf.make_ekf(implementation='auto'), ekf.CompiledEkf)


@pytest.mark.skipif(not ekf.compiled_available(), reason='numba is not installed')
@pytest.mark.parametrize('block', [1, 7])
def test_compiled_estimates_are_the_unrolled_ones_through_resume_retune_and_restart(block):
    # every field of every estimate, bit for bit: the compiled filter keeps state, charge
    # and constants between calls, so a gap resume, a replaced configuration (a zeta
    # schedule does that per block) and a restart after a divergence must reach its kernel
    n = 1600
    t = np.arange(n) / FS
    v, i, _ = simulate(charge_then_hold(n, 2e-3), np.where(t > 0.03, 2.0, 0.0), seed=4)
    runs = {}
    for impl in ('compiled', 'unrolled'):
        filt = ekf.make_ekf(implementation=impl)
        ests = []
        for k in range(0, n, block):
            if k == 399:
                filt.resume_after_gap(v[k:k + block], i[k:k + block], 30, tolerance=0.0)
            if k == 700:
                filt.config = dataclasses.replace(filt.config, zeta_high=1e-2, min_charge=1e-5)
            if k == 1200:
                filt.reset_state(strain=0.01)
            ests.append(filt.step_block(v[k:k + block], i[k:k + block]))
        runs[impl] = ests
    for compiled, unrolled in zip(runs['compiled'], runs['unrolled'], strict=True):
        for name, value in compiled._asdict().items():
            expected = getattr(unrolled, name)
            if name == 'covariance':
                np.testing.assert_array_equal(value, expected)
            else:
                assert type(value) is type(expected) and value == expected, name
    # the estimates stay what they were when later blocks run (no shared buffers)
    assert runs['compiled'][0].covariance is not runs['compiled'][1].covariance


@pytest.mark.skipif(not ekf.compiled_available(), reason='numba is not installed')
def test_a_non_finite_block_leaves_the_compiled_filter_as_it_was():
    filt = ekf.make_ekf(EkfConfig(initial_charge=Q_HOLD), implementation='compiled')
    filt.step_block(np.full(BLOCK, 2000.0), np.zeros(BLOCK))
    before = (filt.state, filt.covariance, filt._charge.charge)
    with pytest.raises(EkfError, match='finite'):
        filt.step_block(np.r_[np.full(BLOCK - 1, 2000.0), np.inf], np.zeros(BLOCK))
    np.testing.assert_array_equal(filt.state, before[0])
    np.testing.assert_array_equal(filt.covariance, before[1])
    assert filt._charge.charge == before[2]
    twin = ekf.make_ekf(EkfConfig(initial_charge=Q_HOLD), implementation='unrolled')
    twin.step_block(np.full(BLOCK, 2000.0), np.zeros(BLOCK))
    assert filt.step_block(np.full(1, 1990.0), np.zeros(1)).strain == \
        twin.step_block(np.full(1, 1990.0), np.zeros(1)).strain


def test_auto_falls_back_to_the_unrolled_filter_without_numba(monkeypatch):
    from de_node_common import jit

    monkeypatch.setattr(jit, 'AVAILABLE', False)
    assert type(ekf.make_ekf(implementation='auto')) is ekf.UnrolledEkf
    with pytest.raises(EkfError, match='needs numba'):
        ekf.make_ekf(implementation='compiled')


def test_charge_integrator_is_exact_for_a_held_current():
    integ = model.ChargeIntegrator(PRM.tau_p, FS, initial_charge=1e-6)
    i = np.full(4000, 2e-6)
    q = np.concatenate([integ.integrate(i[:1000]), integ.integrate(i[1000:])])
    t = np.arange(4000) / FS
    exact = 2e-6 * PRM.tau_p + (1e-6 - 2e-6 * PRM.tau_p) * np.exp(-t / PRM.tau_p)
    np.testing.assert_allclose(q, exact, rtol=1e-10)


def test_converges_from_a_wrong_initial_strain():
    # Transducer charged and at rest at about 1.8 %; the filter starts at 0 %.
    n = int(0.06 * FS)
    eps0 = mat.static_strain(float(mat.energy_from_charge(Q_HOLD, 0.018, PRM)), PRM)
    for _ in range(20):
        eps0 = mat.static_strain(float(mat.energy_from_charge(Q_HOLD, eps0, PRM)), PRM)
    x0 = (eps0, 0.0, 0.0, Q_HOLD)
    v, i, truth = simulate(np.full(n, Q_HOLD / PRM.tau_p), np.zeros(n), x0=x0, seed=1)
    filt = ekf.make_ekf(EkfConfig(initial_charge=Q_HOLD))
    first = filt.step_block(v[:1], i[:1])
    # Strongly observable at 13 uAs: one correction removes most of the 1.8 % error.
    assert abs(first.strain - eps0) < 1e-3
    ests = run(filt, v[1:], i[1:])
    ends = np.minimum(np.arange(BLOCK, n - 1 + BLOCK, BLOCK), n - 1)
    err = np.array([e.strain for e in ests]) - truth[ends, 0]
    assert abs(err[4]) < 1e-3  # after 5 ms: within 0.1 % strain
    assert np.max(np.abs(err[20:])) < 1e-3  # after 20 ms: within 0.1 % strain ...
    assert np.sqrt(np.mean(err[20:] ** 2)) < 3e-4  # ... 0.03 % RMS (2 V noise)
    load = np.array([e.load_force for e in ests])
    assert np.max(np.abs(load[20:])) < 0.2  # N: the jolt in the load estimate has gone


def test_tracks_a_load_step(load_step_run):
    t, force, truth, ests = load_step_run
    strain = np.array([e.strain for e in ests])
    load = np.array([e.load_force for e in ests])
    for lo, hi in ((0.06, 0.1), (0.15, 0.2), (0.25, 0.3)):
        m = (t > lo) & (t < hi)
        err = strain[m] - truth[m, 0]
        assert abs(err.mean()) < 1e-4 and err.std() < 5e-4
        assert abs(np.mean(load[m] - force[m])) < 0.05  # N
        assert np.std(load[m] - force[m]) < 0.1  # N
    # The 2 N step is picked up within 20 ms, the release too.
    for t_step, level in ((0.1, 2.0), (0.2, 0.0)):
        m = (t > t_step + 0.02) & (t < t_step + 0.05)
        assert np.all(np.abs(load[m] - level) < 0.4)
    loaded = (t > 0.15) & (t < 0.2)
    assert truth[loaded, 0].mean() < 0.5 * truth[(t > 0.06) & (t < 0.1), 0].mean()


def test_covariance_stays_positive_definite(load_step_run):
    # stack Eq. (40) as printed is indefinite; the filter's P must not become so.
    for est in load_step_run[3]:
        p = est.covariance
        d = np.sqrt(np.diag(p))
        assert np.linalg.eigvalsh(p / np.outer(d, d)).min() > 0.0


def test_reports_charge_energy_and_zeta(load_step_run):
    t, _, truth, ests = load_step_run
    est = ests[-1]
    q_true = truth[-1, 3]
    assert est.charge == pytest.approx(q_true, rel=1e-6)
    # the field energy of the true charge on the true C_p = 6 nF / (1 - eps)^1.85 (stack Eq. 7, 11)
    c_true = 6e-9 / (1.0 - truth[-1, 0]) ** 1.85
    assert est.capacitance == pytest.approx(c_true, rel=1e-4)
    assert est.energy == pytest.approx(q_true ** 2 / (2.0 * c_true), rel=1e-4)
    assert est.zeta == 1.0 and est.observable and est.held_samples == 0
    assert est.covariance.shape == (4, 4)
    assert ests[0].zeta == pytest.approx(1e-3)  # below 5 uAs at 1 ms


def test_holds_below_the_minimum_charge():
    filt = ekf.make_ekf()
    zeros = np.zeros(BLOCK)
    est = filt.step_block(zeros + np.random.default_rng(2).normal(0, 2, BLOCK), zeros)
    assert not est.observable and est.held_samples == BLOCK
    np.testing.assert_array_equal(filt.state, np.zeros(4))  # q = 0: prediction stays at rest
    # 0.1 uAs (below q_min = 0.3 uAs): still held, never a correction on noise.
    filt = ekf.make_ekf(EkfConfig(initial_charge=0.1e-6))
    est = filt.step_block(np.full(BLOCK, 500.0), np.zeros(BLOCK))
    assert not est.observable and est.held_samples == BLOCK
    assert abs(est.strain) < 1e-6 and np.all(np.isfinite(est.covariance))
    # Above q_min the same filter corrects again.
    est = filt.step_block(np.full(BLOCK, 100.0), np.full(BLOCK, 1e-3))
    assert est.observable and est.held_samples < BLOCK


def test_sensor_based_variant_uses_the_measured_strain(load_step_run):
    n = int(0.3 * FS)
    t = np.arange(n) / FS
    force = np.where((t >= 0.1) & (t < 0.2), 2.0, 0.0)
    _, i, truth = simulate(charge_then_hold(n), force, noise=0.0)
    sensor = SensorBasedEstimator(PRM, FS)
    for k in range(0, n, BLOCK):
        est = sensor.step_block(i[k:k + BLOCK], float(truth[k + BLOCK - 1, 0]))
        if k + BLOCK - 1 == int(0.19 * FS) - 1:
            loaded = est
    true_energy = float(mat.energy_from_charge(truth[-1, 3], truth[-1, 0], PRM))
    assert est.energy == pytest.approx(true_energy, rel=1e-6)
    assert loaded.load_force == pytest.approx(2.0, abs=0.01)  # static balance, stack Eq. (19)
    assert math.isnan(est.strain_rate) and est.covariance.size == 0
    no_load = SensorBasedEstimator(PRM, FS, static_load=False).step_block(i[:BLOCK], 0.0)
    assert math.isnan(no_load.load_force)


def test_bad_blocks_and_configs_raise():
    filt = ekf.make_ekf()
    with pytest.raises(EkfError, match='one length'):
        filt.step_block(np.zeros(3), np.zeros(4))
    with pytest.raises(EkfError, match='finite'):
        filt.step_block(np.array([np.nan]), np.zeros(1))
    with pytest.raises(EkfError, match='EkfConfig.sample_rate'):
        EkfConfig(sample_rate=0.0)
    with pytest.raises(EkfError, match='EkfConfig.min_charge'):
        EkfConfig(min_charge=-1.0)
    with pytest.raises(EkfError, match='symmetric 4x4'):
        EkfConfig(process_noise=((1.0, 2.0), (2.0, 1.0)))
    with pytest.raises(EkfError, match='initial_covariance'):
        EkfConfig(initial_covariance=(1.0, 1.0, 0.0, 1.0))
    with pytest.raises(EkfError, match="'unrolled' or 'filterpy'"):
        ekf.make_ekf(implementation='fast')
    with pytest.raises(EkfError, match='strain must be finite and < 1'):
        SensorBasedEstimator().step_block(np.zeros(2), 1.0)


def test_nearest_psd_projects_eq40():
    q = ekf_config.nearest_psd(ekf_config.PAPER_PROCESS_NOISE)
    assert np.linalg.eigvalsh(ekf_config.PAPER_PROCESS_NOISE).min() < 0.0
    assert np.linalg.eigvalsh(q).min() > -1e-9
    assert q[3, 3] == pytest.approx(7.6e4, rel=1e-6)


def test_divergence_is_detected_and_reset_keeps_the_charge():
    from de_self_sensing.ekf_filters import make_ekf
    ekf = make_ekf(EkfConfig(initial_charge=5e-6))
    assert ekf.diverged() == ''
    x, p = ekf._get_state()
    ekf._set_state(np.array([0.9, 0.0, 0.0, 0.0]), p)
    assert 'strain' in ekf.diverged()
    q_before = ekf._charge.charge
    ekf.reset_state()
    assert ekf.diverged() == '' and ekf.state[0] == 0.0
    assert ekf._charge.charge == q_before
    ekf._set_state(np.array([0.0, 0.0, 0.0, np.nan]), p)
    assert 'non-finite' in ekf.diverged()


def _gap_case(kind):
    """A simulated run and the block range [start, end) whose samples are lost."""
    n = int(0.3 * FS)
    t = np.arange(n) / FS
    force = np.zeros(n)
    if kind == 'charged during the gap':  # 20 ms charge, most of it unseen
        current = np.where(t < 0.02, Q_HOLD / 0.02, Q_HOLD / PRM.tau_p)
        gap = (0.005, 0.03)
    elif kind == 'half discharged during the gap':
        current = np.where(t < 0.005, Q_HOLD / 0.005, Q_HOLD / PRM.tau_p)
        current = np.where((t > 0.1) & (t < 0.11), -0.5 * Q_HOLD / 0.01, current)
        gap = (0.095, 0.12)
    else:  # 'loaded during the gap': the charge is held, a 2 N load moves the strain
        current = np.where(t < 0.005, Q_HOLD / 0.005, Q_HOLD / PRM.tau_p)
        force = np.where(t > 0.1, 2.0, 0.0)
        gap = (0.095, 0.11)
    v, i, truth = simulate(current, force)
    return v, i, truth, tuple(round(g * FS) // BLOCK * BLOCK for g in gap)


@pytest.mark.parametrize('kind, reanchored', [
    ('charged during the gap', True), ('half discharged during the gap', True),
    ('loaded during the gap', False)])
def test_after_lost_samples_the_charge_comes_from_the_voltage(kind, reanchored):
    v, i, truth, (lost, back) = _gap_case(kind)
    filt = ekf.make_ekf()
    for k in range(0, lost, BLOCK):
        filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK])
    resume = filt.resume_after_gap(v[back:back + BLOCK], i[back:back + BLOCK], back - lost,
                                   tolerance=0.05)
    assert resume.reanchored == reanchored and resume.missing == back - lost
    ests = [filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK]) for k in range(back, v.size, BLOCK)]
    ends = np.arange(back, v.size, BLOCK) + BLOCK - 1
    energy = mat.energy_from_charge(truth[ends, 3], truth[ends, 0], PRM)
    est_energy = np.array([e.energy for e in ests])
    err = np.array([e.strain for e in ests]) - truth[ends, 0]
    # from the first block after the gap on: the energy within 0.5 %; the strain within
    # 0.15 % RMS (re-anchored at rest, a stack whose Maxwell element still relaxes after the
    # discharge keeps a 0.1 % strain bias: one voltage cannot tell charge from strain)
    assert np.max(np.abs(est_energy / energy - 1.0)) < 5e-3
    assert np.sqrt(np.mean(err ** 2)) < 1.5e-3


def test_zeta_low_above_zeta_high_is_refused():
    with pytest.raises(EkfError, match='zeta_low .* must not exceed zeta_high'):
        EkfConfig(zeta_low=0.5, zeta_high=0.1)
    assert EkfConfig(zeta_low=1e-3, zeta_high=1e-3).zeta_low == 1e-3  # equal: one zeta


@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
@pytest.mark.parametrize('x, p_change', [
    ((0.01, 0.0, 0.0, 1e3), None),  # physical
    ((0.5, 0.0, -0.5, 1e8), None),  # on every limit: accepted
    ((0.5000001, 0.0, 0.0, 0.0), None),
    ((0.0, 0.0, -0.51, 0.0), None),
    ((0.0, 0.0, 0.0, -1.1e8), None),
    ((0.0, 1e300, 0.0, 0.0), None),  # a huge strain rate is finite: accepted
    ((0.0, np.nan, 0.0, 0.0), None),
    ((0.0, 0.0, 0.0, 0.0), ((1, 2), np.inf)),
    ((0.0, 0.0, 0.0, 0.0), ((2, 2), -1e-30)),
    ((0.0, 0.0, 0.0, 0.0), ((3, 3), -0.0)),  # a zero variance is not negative
    ((0.0, 1.7e308, 0.0, 0.0), ((0, 3), 1.7e308)),  # finite entries whose sum overflows
])
def test_the_compiled_filters_divergence_guard_says_what_the_readable_one_says(x, p_change):
    from de_self_sensing.ekf_filters import CompiledEkf
    from de_self_sensing.ekf_config import divergence
    ekf = CompiledEkf(EkfConfig(initial_charge=5e-6))
    _, p = ekf._get_state()
    if p_change is not None:
        (i, j), value = p_change
        p[i, j] = p[j, i] = value
    ekf._set_state(np.array(x), p)
    x_now, p_now = ekf._get_state()
    assert ekf.diverged() == divergence(x_now, p_now, 0.5, 1.0e8)
    assert ekf.diverged(0.01, 1e3) == divergence(x_now, p_now, 0.01, 1e3)
