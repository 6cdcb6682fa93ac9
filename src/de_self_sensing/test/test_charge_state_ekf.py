"""Tests of the charge-state EKF (charge_state_ekf), no de_hw_sim."""

import numpy as np
import pytest

from de_self_sensing import ekf_filters as ekf
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.charge_state_ekf import ChargeStateEkf
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_model import EkfError
from support.stack_sim import BLOCK
from support.stack_sim import charge_then_hold
from support.stack_sim import FS
from support.stack_sim import simulate

CURRENT_NOISE = 2e-6  # A RMS, the bench's
CURRENT_OFFSET = 0.5e-6  # A: stack Eq. 10 integrates it to a ramp of 0.5 nC per ms


def _run(filt, v, i):
    return [filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK]) for k in range(0, v.size, BLOCK)]


def _charge_errors(force, seed=5, offset=0.0):
    """Charge error (C) at each block's last sample: the paper's EKF, the charge-state EKF."""
    n = force.size
    v, i, truth = simulate(charge_then_hold(n), force, seed=seed)
    i_m = i + offset + CURRENT_NOISE * np.random.default_rng(seed).standard_normal(n)
    q = truth[BLOCK - 1::BLOCK, 3]
    cfg = ChargeStateConfig(current_noise=CURRENT_NOISE)
    paper = np.array([e.charge for e in _run(ekf.make_ekf(), v, i_m)]) - q
    state = _run(ChargeStateEkf(charge_config=cfg), v, i_m)
    return paper, np.array([e.charge for e in state]) - q, state, truth[BLOCK - 1::BLOCK]


def test_the_voltage_stops_the_charge_random_walk_while_the_load_holds():
    n = int(0.3 * FS)
    paper, state, _, _ = _charge_errors(np.full(n, 1.0), offset=CURRENT_OFFSET)
    t = (np.arange(paper.size) + 1) * BLOCK / FS
    early, late = np.argmin(np.abs(t - 0.05)), slice(-20, None)
    # stack Eq. (10) alone: the integrated offset and noise walk on (125 nC in 0.25 s); the
    # charge-state filter sees it only while the load holds (a step freezes its charge for
    # about 50 ms, which a ramp does not forgive)
    assert abs(np.mean(paper[late]) - paper[early]) > 100e-9
    # with the charge a state, corrected from the voltage: it stays within a few nC
    assert abs(np.mean(state[late]) - state[early]) < 10e-9
    assert np.max(np.abs(state[late])) < 0.5 * np.max(np.abs(paper[late]))


def test_a_load_step_goes_to_the_load_not_to_the_charge():
    n = int(0.3 * FS)
    t = np.arange(n) / FS
    force = np.where((t >= 0.1) & (t < 0.2), 2.0, 0.0)
    _, err, state, truth = _charge_errors(force)
    tb = t[BLOCK - 1::BLOCK]
    f_hat = np.array([e.load_force for e in state])
    loaded = (tb > 0.12) & (tb < 0.2)
    assert np.all(np.abs(f_hat[loaded] - 2.0) < 0.1)  # found within 20 ms
    assert np.all(np.abs(f_hat[tb > 0.25]) < 0.1)  # and its release
    # the step moved the voltage by ~50 V, worth 2.3 % of the charge: the charge took none
    assert np.max(np.abs(err[tb > 0.05])) < 1e-3 * np.max(truth[:, 3])
    eps_hat = np.array([e.strain for e in state])
    assert np.mean(np.abs(eps_hat[loaded] - truth[loaded, 0])) < 0.02 * np.mean(truth[loaded, 0])


def test_zeta_is_high_after_the_step_and_steady_later():
    n = int(0.2 * FS)
    t = np.arange(n) / FS
    _, _, state, _ = _charge_errors(np.where(t >= 0.1, 2.0, 0.0))
    tb = t[BLOCK - 1::BLOCK]
    zeta = np.array([e.zeta for e in state])
    # zeta_high decays with settle = 5 ms: zeta_steady 1e-6 about 70 ms after a misfit
    assert np.all(zeta[(tb > 0.085) & (tb < 0.1)] == ChargeStateConfig().zeta_steady)
    assert np.max(zeta[(tb > 0.1) & (tb < 0.103)]) > 0.5  # the paper's zeta_high, decaying
    assert zeta[-1] == ChargeStateConfig().zeta_steady


@pytest.mark.parametrize('name', ['current_noise', 'initial_charge_std', 'zeta_steady',
                                  'threshold', 'settle', 'charge_zeta'])
def test_bad_settings_are_refused(name):
    with pytest.raises(EkfError, match=name):
        ChargeStateConfig(**{name: 0.0})


def test_reset_keeps_the_charge_and_a_gap_reanchors_it():
    n = int(0.1 * FS)
    v, i, truth = simulate(charge_then_hold(n), np.zeros(n), seed=2)
    filt = ChargeStateEkf()
    _run(filt, v, i)
    q = filt.estimate().charge
    filt.reset_state(strain=0.01)
    assert filt.estimate().charge == q and filt.estimate().strain == 0.01
    assert filt.diverged() == ''
    # a gap during which the converter removed a tenth of the charge: re-anchored at rest
    scale = 0.9 ** (1 / 1.85)  # C_p ~ (1 - eps)^-kappa: about the voltage of 0.9 q at rest
    resume = filt.resume_after_gap(v[-BLOCK:] * scale, i[-BLOCK:], 200, 0.01)
    assert resume.reanchored
    assert filt.estimate().charge == pytest.approx(resume.measured)
    assert resume.measured < 0.95 * truth[-1, 3]
    filt.x[0] = np.nan
    assert 'non-finite' in filt.diverged()


def test_the_kernel_is_the_reference_recursion():
    n = int(0.15 * FS)
    t = np.arange(n) / FS
    v, i, _ = simulate(charge_then_hold(n), np.where(t >= 0.1, 2.0, 0.0), seed=3)
    i = i + CURRENT_NOISE * np.random.default_rng(3).standard_normal(n)
    runs = {}
    for impl in ('kernel', 'reference'):
        filt = ChargeStateEkf(implementation=impl)
        rows = []
        for k in range(0, n, BLOCK):
            e = filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK])
            rows.append(np.r_[filt.x, filt.P.ravel(), e.zeta, e.held_samples, e.observable])
        runs[impl] = np.array(rows)
    scale = np.abs(runs['reference']).max(axis=0)
    scale[scale == 0.0] = 1.0
    assert np.max(np.abs(runs['kernel'] - runs['reference']) / scale) < 1e-12


@pytest.mark.parametrize('impl', ['kernel', 'reference'])
def test_a_replaced_config_acts_from_the_next_block(impl):
    n = int(0.1 * FS)
    v, i, _ = simulate(charge_then_hold(n), np.zeros(n), seed=1)
    filt = ChargeStateEkf(implementation=impl)
    _run(filt, v[:n // 2], i[:n // 2])
    x = filt.x.copy()
    filt.config = EkfConfig(zeta_low=1e-4, zeta_high=1e-4)  # a live change
    np.testing.assert_array_equal(filt.x, x)  # the state is kept
    est = filt.step_block(v[n // 2:n // 2 + BLOCK], i[n // 2:n // 2 + BLOCK])
    assert est.zeta <= 1e-4
