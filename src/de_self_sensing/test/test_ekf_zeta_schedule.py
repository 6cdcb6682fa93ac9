"""Tests of the innovation-scheduled zeta (ekf_zeta_schedule), no de_hw_sim."""

import numpy as np
import pytest

from de_self_sensing import ekf_filters as ekf
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.ekf_zeta_schedule import ScheduledZetaEkf
from de_self_sensing.ekf_zeta_schedule import ZetaSchedule
from support.stack_sim import BLOCK
from support.stack_sim import charge_then_hold
from support.stack_sim import FS
from support.stack_sim import simulate

LOAD_ON, LOAD_OFF = 0.1, 0.2  # s, a 2 N tension


@pytest.fixture(scope='module')
def load_step():
    """A 2 N step on a stack charged to about 2.2 kV: 2 V voltage noise, exact current."""
    n = int(0.3 * FS)
    t = np.arange(n) / FS
    force = np.where((t >= LOAD_ON) & (t < LOAD_OFF), 2.0, 0.0)
    v, i, truth = simulate(charge_then_hold(n), force, seed=4)
    return t[BLOCK - 1::BLOCK], truth[BLOCK - 1::BLOCK, 0], v, i


def _run(filt, v, i):
    zetas, strain, force = [], [], []
    for k in range(0, v.size, BLOCK):
        est = filt.step_block(v[k:k + BLOCK], i[k:k + BLOCK])
        zetas.append(est.zeta)
        strain.append(est.strain)
        force.append(est.load_force)
    return np.array(zetas), np.array(strain), np.array(force)


def test_zeta_high_follows_the_load_change_and_steady_holds_it(load_step):
    t, _, v, i = load_step
    zeta, _, force = _run(ScheduledZetaEkf(schedule=ZetaSchedule(zeta_steady=1e-4)), v, i)
    steady = (t > 0.06) & (t < LOAD_ON)
    assert np.all(zeta[steady] == 1e-4)
    after = (t >= LOAD_ON + 1e-3) & (t < LOAD_ON + 15e-3)  # the step seen, zeta_high held
    assert np.all(zeta[after] == 1.0)
    assert np.all(zeta[(t > LOAD_ON + 0.06) & (t < LOAD_OFF)] == 1e-4)
    # the load is followed as fast as with the paper's zeta = 1: 90 % of 2 N within 20 ms
    assert np.all(force[(t > LOAD_ON + 0.02) & (t < LOAD_OFF)] > 1.8)


def test_the_steady_zeta_suppresses_the_voltage_noise_under_load(load_step):
    t, eps, v, i = load_step
    loaded = (t > LOAD_OFF - 0.04) & (t < LOAD_OFF)
    _, paper, _ = _run(ekf.make_ekf(), v, i)
    _, scheduled, _ = _run(ScheduledZetaEkf(schedule=ZetaSchedule(zeta_steady=1e-4)), v, i)
    noise_paper = np.std(paper[loaded] - eps[loaded])
    noise_scheduled = np.std(scheduled[loaded] - eps[loaded])
    assert noise_scheduled < noise_paper / 2
    assert np.mean(np.abs(scheduled[loaded] - eps[loaded])) < 0.01 * np.mean(eps[loaded])


def test_the_paper_zeta_schedule_is_kept_with_zeta_steady_equal_to_zeta_high(load_step):
    _, _, v, i = load_step
    _, paper, _ = _run(ekf.make_ekf(), v, i)
    _, same, _ = _run(ScheduledZetaEkf(schedule=ZetaSchedule(zeta_steady=1.0)), v, i)
    np.testing.assert_array_equal(same, paper)  # exact: one configuration, the same filter code


@pytest.mark.parametrize('kwargs, match', [({'zeta_steady': 0.0}, 'zeta_steady'),
                                           ({'threshold': -1.0}, 'threshold'),
                                           ({'hold': float('nan')}, 'hold')])
def test_bad_schedules_are_refused(kwargs, match):
    with pytest.raises(EkfError, match=match):
        ZetaSchedule(**kwargs)


def test_a_steady_zeta_above_zeta_high_is_refused():
    with pytest.raises(EkfError, match='must not exceed zeta_high'):
        ScheduledZetaEkf(EkfConfig(zeta_high=1e-3), ZetaSchedule(zeta_steady=1e-2))
