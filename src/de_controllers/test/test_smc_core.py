"""Tests of the sliding-mode energy controller (de_controllers.smc)."""

import math

import numpy as np
import pytest

from de_controllers import smc
from de_controllers.smc import SlidingModeController
from de_controllers.smc import SmcConfig
from de_controllers.smc import SmcError
from de_models import stack as mat
from de_models.stack import StackParameters

PRM = StackParameters()
DT = 50e-6  # s, 20 kHz controller
T_S_PER_A = 2.5e-6  # s/A: boundary-conduction flyback, T_S grows with I_m,max


def run_plant(ctrl, setpoint, duration, *, free=True, energy0=0.0, substeps=10):
    """
    Reduced system stack Eq. 23 (energy form of stack Eq. 6) fed by an ideal constant-power
    converter: p = power * Delta U_max(I) / T_S(I), T_S = 2.5 us/A * I (9.6 W at 8 A).

    :returns: arrays of time, energy, power and peak current per controller step.
    """
    n = int(round(duration / DT))
    e = ed = ee = 0.0
    u = energy0
    g, r, h = PRM.gamma1, PRM.e1 / PRM.eta1, DT / substeps
    out = np.empty((n, 4))
    for k in range(n):
        u_set = setpoint(k * DT)
        power, current = ctrl.update(u_set, u, DT, strain=e, strain_rate=ed,
                                     maxwell_strain=ee)
        p = power * ctrl.energy_increment(current) / (T_S_PER_A * current)
        out[k] = k * DT, u, power, current
        for _ in range(substeps):
            s = 1.0 - e
            acc = 0.0
            if free:
                sact = (2 * u / PRM.volume - float(mat.elastic_tension(e, PRM))
                        - PRM.eta_e * ed - PRM.e1 * ee)
                acc = g * sact / s  # stack Eq. 23, row 1, no load
            du = -2.0 * u * (ed / s + 1.0 / PRM.tau_p) + p  # stack Eq. 23, row 3
            e, ed, ee, u = e + h * ed, ed + h * acc, ee + h * (ed - r * ee), u + h * du
            u = max(u, 0.0)
    return out.T


def switches(power):
    return int(np.count_nonzero(np.diff(power)))


def test_eq34_gives_the_model_notes_values():
    omega, damping = smc.sliding_parameters(PRM)
    assert omega == pytest.approx(2463.0, abs=1.0)
    assert damping == pytest.approx(3.04, abs=0.005)
    ctrl = SlidingModeController()
    assert ctrl.omega_g == omega and ctrl.damping == damping
    assert ctrl.c == pytest.approx((omega ** 2, 2 * damping * omega, 1.0))


@pytest.mark.parametrize('eps', [0.0, 0.015, -0.01])
def test_transformation_gives_the_standard_canonical_form(eps):
    g, s, v = PRM.gamma1, 1 - eps, PRM.volume
    u_hat = 12e-3
    a_u = np.array([  # stack Eq. 25 at rest (d(eps)/dt = 0)
        [-g * PRM.eta_e / s, -g * PRM.e1 / s, g * 2 / v / s],
        [1.0, -PRM.e1 / PRM.eta1, 0.0],
        [-2 * u_hat / s, 0.0, -2 / PRM.tau_p],
    ])
    t = smc.transformation_matrix(eps, PRM)
    a_r = t @ a_u @ np.linalg.inv(t)
    np.testing.assert_allclose(a_r[:2], [[0, 1, 0], [0, 0, 1]], atol=1e-9 * np.abs(a_r).max())
    np.testing.assert_allclose(t @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-12)


def test_switching_function_is_the_energy_error_with_eq34():
    ctrl = SlidingModeController()
    x = (0.0, 3.0, 0.002)  # strain, strain rate, Maxwell strain
    assert ctrl.switching_function(-1e-3, *x) == pytest.approx(-1e-3, abs=1e-12)
    c = np.array(ctrl.c)
    t = smc.transformation_matrix(0.01, PRM)
    dx = np.array([3.0, 0.002, -1e-3])
    assert ctrl.switching_function(-1e-3, 0.01, 3.0, 0.002) == pytest.approx(c @ t @ dx)
    table1 = SlidingModeController(SmcConfig(omega_g=smc.TABLE1_OMEGA_G,
                                             damping=smc.TABLE1_DAMPING))
    assert table1.switching_function(-1e-3, *x) != pytest.approx(-1e-3, abs=1e-6)


def test_reaches_the_sliding_surface_and_holds_a_band():
    ctrl = SlidingModeController()
    t, u, power, current = run_plant(ctrl, lambda t: 12e-3 if t >= 1e-3 else 0.0, 0.03)
    err = u - 12e-3
    reach = t[np.argmax((t > 1e-3) & (np.abs(err) < 0.5e-3))]
    assert reach - 1e-3 < 2.5e-3  # 12 mJ at 9.6 W: 1.25 ms, "within a few ms"
    steady = t > 10e-3
    band = 4 * ctrl.energy_increment(4.0) + 4.8 * DT  # delta_S(4 A) + one step at 4.8 W
    assert np.max(np.abs(err[steady])) < band
    assert np.std(err[steady]) < 0.2e-3


def test_three_point_switches_less_than_two_point():
    def step(t):
        return 12e-3 if t >= 1e-3 else 6.75e-3

    counts, spread = {}, {}
    for law in ('two_point', 'three_point'):
        ctrl = SlidingModeController(SmcConfig(law=law, adaptive_current=(law != 'two_point')))
        t, u, power, _ = run_plant(ctrl, step, 0.03, energy0=6.75e-3)
        counts[law] = switches(power[t > 10e-3])
        spread[law] = np.std(u[t > 10e-3] - 12e-3)
    assert counts['three_point'] < 0.2 * counts['two_point']
    assert spread['three_point'] < 0.3e-3


def test_peak_current_adapts_with_the_switching_function():
    ctrl = SlidingModeController()
    assert ctrl.peak_current(0.0) == 4.0
    assert ctrl.peak_current(-5e-3) == 8.0
    assert ctrl.peak_current(1.2e-3) == pytest.approx(6.0)
    t, u, _, current = run_plant(ctrl, lambda t: 12e-3 if t >= 1e-3 else 0.0, 0.02)
    assert np.all(current[(t > 1e-3) & (t < 1.5e-3)] == 8.0)  # right after the step
    assert np.all(current[t > 10e-3] == 4.0)  # at steady state
    fixed = SlidingModeController(SmcConfig(adaptive_current=False))
    assert fixed.update(12e-3, 0.0, DT).peak_current == 8.0


def test_never_charges_above_the_energy_limit():
    ctrl = SlidingModeController(SmcConfig(energy_max=15e-3))
    assert ctrl.update(20e-3, 15e-3, DT).power == 0
    assert ctrl.update(20e-3, 16e-3, DT).power == -1  # setpoint clipped to 15 mJ
    t, u, power, _ = run_plant(ctrl, lambda t: 30e-3, 0.02)
    assert np.all(power[u >= 15e-3] <= 0)
    assert u.max() < 15e-3 + 9.6 * DT


def test_two_point_law_signs():
    ctrl = SlidingModeController(SmcConfig(law='two_point'))
    assert ctrl.update(12e-3, 11e-3, DT).power == 1
    assert ctrl.update(12e-3, 13e-3, DT).power == -1
    assert ctrl.update(12e-3, 12e-3, DT).power == 0


def test_three_point_hysteresis_keeps_an_ongoing_charge():
    ctrl = SlidingModeController(SmcConfig(adaptive_current=False))
    delta = 4 * ctrl.energy_increment(8.0)
    assert ctrl.update(12e-3, 12e-3 - 1.5 * delta, DT).power == 1
    assert ctrl.update(12e-3, 12e-3 - 0.5 * delta, DT).power == 1  # still charging
    assert ctrl.update(12e-3, 12e-3 + 0.5 * delta, DT).power == 0  # crossed S = 0
    assert ctrl.update(12e-3, 12e-3 - 0.5 * delta, DT).power == 0  # inside the band
    diff = SlidingModeController(SmcConfig(switching_rate='difference'))
    diff.update(12e-3, 12e-3 + 0.2 * delta, DT)
    assert diff.update(12e-3, 12e-3 + 0.1 * delta, DT).power == -1  # S falling: stack Eq. 39


def test_reconfigure_keeps_an_ongoing_charge_and_takes_the_new_settings():
    ctrl = SlidingModeController(SmcConfig(adaptive_current=False))
    delta = 4 * ctrl.energy_increment(8.0)
    assert ctrl.update(12e-3, 12e-3 - 1.5 * delta, DT).power == 1  # charging
    table1 = SmcConfig(adaptive_current=False, peak_current_min=4.0, peak_current_max=4.0,
                       omega_g=smc.TABLE1_OMEGA_G, damping=smc.TABLE1_DAMPING)
    ctrl.reconfigure(table1)
    assert ctrl.omega_g == 2430.0 and ctrl.c == (2430.0 ** 2, 2 * 3.0 * 2430.0, 1.0)
    # inside the new (4 A) band below the setpoint: the charge goes on at the new current,
    # where a controller started with these settings stays off (stack Eq. 39)
    inside = 12e-3 - 0.5 * 4 * ctrl.energy_increment(4.0)
    assert ctrl.update(12e-3, inside, DT) == (1, 4.0)
    assert SlidingModeController(table1).update(12e-3, inside, DT) == (0, 4.0)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'law': 'one_point'}, 'SmcConfig.law'),
    ({'omega_g': -1.0}, 'SmcConfig.omega_g'),
    ({'peak_current_min': 9.0}, 'SmcConfig.peak_current_max'),
    ({'magnetizing_inductance': 0.0}, 'SmcConfig.magnetizing_inductance'),
    ({'adapt_high': 1e-4}, 'SmcConfig.adapt_high'),
    ({'energy_max': math.nan}, 'SmcConfig.energy_max'),
    ({'switching_rate': 'model'}, 'SmcConfig.switching_rate'),
])
def test_bad_config_raises(kwargs, match):
    with pytest.raises(SmcError, match=match):
        SmcConfig(**kwargs)


def test_bad_inputs_raise():
    ctrl = SlidingModeController()
    with pytest.raises(SmcError, match='finite'):
        ctrl.update(math.nan, 0.0, DT)
    with pytest.raises(SmcError, match='dt > 0'):
        ctrl.update(1e-3, 0.0, 0.0)
