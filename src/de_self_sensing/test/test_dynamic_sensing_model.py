"""The rate-aware sensing model: recursion, fit of known time constants, refusals."""

import math

import numpy as np
import pytest

from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
from de_self_sensing.dynamic_sensing_model import fit_dynamic_model
from de_self_sensing.dynamic_sensing_model import lowpass_series
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.sensing_model import CubicSensingModel
from de_self_sensing.sensing_model import SensingModelError

CUBIC = CubicSensingModel(coefficients=(3.0e-4, 2.5e-4, -2.0e-6, -1.0e-6),
                          capacitance_ref=627e-12, capacitance_scale=10e-12)
TRUE = DynamicSensingModel(static=CUBIC, time_constants=(1.5, 12.0), gains=(-3e-5, 4e-5))


def calibration_like(duration=220.0, seed=0, noise=0.5e-6):
    """C at 32 Hz under a 0.01 + 0.05 Hz drive, z from the true model plus laser noise."""
    t = np.arange(int(duration * 32)) / 32.0
    x = -np.cos(2 * np.pi * 0.01 * t) * 0.5 - np.cos(2 * np.pi * 0.05 * t) * 0.5
    c = 627e-12 + 10e-12 * x
    z = TRUE.displacement_series(t, c)
    return t, c, z + np.random.default_rng(seed).normal(0.0, noise, t.size)


def test_the_fit_recovers_known_time_constants_and_gains():
    t, c, z = calibration_like()
    fit = fit_dynamic_model(t, c, z, fit_mask=t > 20.0)
    taus, gains = fit.model.time_constants, fit.model.gains
    assert taus[0] == pytest.approx(1.5, rel=0.15)
    assert taus[1] == pytest.approx(12.0, rel=0.15)
    assert gains[0] == pytest.approx(-3e-5, rel=0.15)
    assert gains[1] == pytest.approx(4e-5, rel=0.15)
    assert fit.residual_rms == pytest.approx(0.5e-6, rel=0.1)  # down to the laser noise
    # the grid scan is reported best first, and the polish did not do worse than it
    assert fit.scan[0][1] <= fit.scan[-1][1]
    assert fit.residual_rms <= fit.scan[0][1] + 1e-15


def test_a_static_curve_is_fitted_with_negligible_rate_terms():
    t, c, _ = calibration_like()
    z = np.asarray(CUBIC.displacement(c)) + np.random.default_rng(1).normal(0, 0.5e-6, t.size)
    fit = fit_dynamic_model(t, c, z, fit_mask=t > 20.0)
    x_range = 1.0  # |x_j - x| <= ~1 over the calibration: gains below 1 um are negligible
    assert all(abs(g) * x_range < 1.5e-6 for g in fit.model.gains)


def test_the_streaming_tracker_gives_the_batch_series():
    t, c, _ = calibration_like(duration=60.0)
    keep = np.ones(t.size, bool)
    keep[100:110] = False  # missing estimates: dt spans the gap
    batch = TRUE.displacement_series(t[keep], c[keep])
    tracker = TRUE.tracker()
    stream = [tracker.update(ti, ci) for ti, ci in zip(t[keep], c[keep])]
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-15)
    assert tracker.displacement == stream[-1]


def test_in_steady_state_the_model_is_its_cubic():
    tracker = TRUE.tracker()
    for k in range(2000):  # 62 s at 32 Hz: five times the longest time constant
        z = tracker.update(k / 32.0, 630e-12)
    assert z == pytest.approx(CUBIC.displacement(630e-12), abs=1e-12)


def test_a_cubic_tracker_is_the_cubic():
    tracker = SensingModelTracker(CUBIC)
    assert tracker.update(0.0, 630e-12) == CUBIC.displacement(630e-12)
    assert tracker.update(1.0, 622e-12) == CUBIC.displacement(622e-12)


def test_lowpass_is_the_exact_first_order_step_response():
    t = np.arange(100) * 0.1
    x = np.where(t > 0.0, 1.0, 0.0)
    (y,) = lowpass_series(t, x, (2.0,))
    # each x[k] is taken as the value over (t[k-1], t[k]]: the step acts from t[0] on
    np.testing.assert_allclose(y[1:], 1.0 - np.exp(-t[1:] / 2.0), atol=1e-12)
    assert y[0] == 0.0


def test_parameter_file_round_trip():
    again = DynamicSensingModel.from_dict(TRUE.to_dict())
    assert again == TRUE
    with pytest.raises(SensingModelError, match='miss'):
        DynamicSensingModel.from_dict(CUBIC.to_dict())


@pytest.mark.parametrize('taus, gains, match', [
    ((1.0, 1.5), (0.0, 0.0), 'at least 2'),  # too close: a derivative, not a creep mode
    ((10.0, 1.0), (0.0, 0.0), 'ascending'),
    ((1.0,), (0.0, 0.0), 'one gain per'),
    ((0.01,), (0.0,), 'outside'),
    ((1.0,), (math.nan,), 'finite'),
])
def test_bad_models_are_refused(taus, gains, match):
    with pytest.raises(SensingModelError, match=match):
        DynamicSensingModel(static=CUBIC, time_constants=taus, gains=gains)


def test_bad_fit_inputs_are_refused():
    t, c, z = calibration_like(duration=30.0)
    with pytest.raises(SensingModelError, match='differ in length'):
        fit_dynamic_model(t[:-1], c, z)
    with pytest.raises(SensingModelError, match='finite'):
        fit_dynamic_model(t, np.where(t > 5, np.nan, c), z)
    with pytest.raises(SensingModelError, match='strictly increasing'):
        fit_dynamic_model(t[::-1], c, z)
    with pytest.raises(SensingModelError, match='n_time_constants'):
        fit_dynamic_model(t, c, z, n_time_constants=0)
    tracker = TRUE.tracker()
    with pytest.raises(SensingModelError, match='finite'):
        tracker.update(0.0, math.nan)
