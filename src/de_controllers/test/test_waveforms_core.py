"""Tests of the setpoint waveforms."""

import math

import numpy as np
import pytest

from de_controllers.waveforms import MultiSine
from de_controllers.waveforms import PeriodicWaveform
from de_controllers.waveforms import StepList
from de_controllers.waveforms import Sweep
from de_controllers.waveforms import WaveformError

T = np.linspace(0.0, 100.0, 400_001)  # 0.25 ms steps over five 20 s periods


@pytest.mark.parametrize('shape', ['sine', 'sawtooth', 'square', 'triangle'])
def test_periodic_shapes_span_the_paper_range_with_the_paper_period(shape):
    wave = PeriodicWaveform(shape=shape)  # 0.2-0.6 mm at 0.05 Hz
    r = wave.value(T)
    assert r.min() == pytest.approx(0.2e-3, abs=1e-12)
    assert r.max() == pytest.approx(0.6e-3, abs=1e-8)  # the sawtooth's top is a limit
    assert wave.value(0.0) == pytest.approx(0.2e-3)  # starts at the minimum
    np.testing.assert_allclose(wave.value(T[:4000] + 20.0), r[:4000], atol=1e-12)


def test_shape_details():
    assert PeriodicWaveform('sine').value(10.0) == pytest.approx(0.6e-3)
    assert PeriodicWaveform('triangle').value(5.0) == pytest.approx(0.4e-3)
    assert PeriodicWaveform('sawtooth').value(15.0) == pytest.approx(0.5e-3)
    square = PeriodicWaveform('square').value(np.array([9.99, 10.0]))
    np.testing.assert_allclose(square, [0.2e-3, 0.6e-3])
    assert PeriodicWaveform('sine', phase=0.5).value(0.0) == pytest.approx(0.6e-3)


def test_eq12_multisine_in_metres():
    wave = MultiSine()
    t = np.array([0.0, 5.0, 25.0, 75.0])
    expected_mm = 0.05 * np.sin(0.1 * np.pi * t) + 0.05 * np.sin(0.02 * np.pi * t + np.pi) + 0.3
    np.testing.assert_allclose(wave.value(t), expected_mm * 1e-3, rtol=1e-12)
    r = wave.value(T)
    # Inside 0.2-0.4 mm; the two peaks never coincide, so the extremes are 0.209/0.391 mm.
    assert 0.2e-3 < r.min() < 0.21e-3 and 0.39e-3 < r.max() < 0.4e-3
    np.testing.assert_allclose([r.min(), r.max()], [0.20921e-3, 0.39079e-3], atol=1e-8)


@pytest.mark.parametrize('method', ['linear', 'logarithmic'])
def test_sweep_frequency_and_bounds(method):
    sweep = Sweep(start_frequency=0.1, end_frequency=2.0, duration=50.0, offset=0.4e-3,
                  amplitude=0.1e-3, method=method)
    assert sweep.frequency(0.0) == pytest.approx(0.1)
    assert sweep.frequency(50.0) == pytest.approx(2.0)
    mid = 1.05 if method == 'linear' else math.sqrt(0.2)
    assert sweep.frequency(25.0) == pytest.approx(mid)
    t = np.linspace(0.0, 50.0, 200_001)
    r = sweep.value(t)
    assert r[0] == pytest.approx(0.4e-3)
    assert r.max() == pytest.approx(0.5e-3, rel=1e-6) and r.min() == pytest.approx(0.3e-3,
                                                                                     rel=1e-5)
    # Instantaneous frequency = d(phase)/dt: count the cycles numerically.
    cycles = np.sum(np.diff(np.signbit(r - 0.4e-3).astype(int)) != 0) / 2.0
    expected = (0.1 + 2.0) / 2 * 50.0 if method == 'linear' else 1.9 * 50.0 / math.log(20.0)
    assert cycles == pytest.approx(expected, abs=1.0)
    np.testing.assert_allclose(sweep.value([-1.0, 51.0]), [0.4e-3, 0.4e-3])


def test_step_list():
    steps = StepList(steps=((1.0, 0.2e-3), (5.0, 0.5e-3)), initial=0.0)
    np.testing.assert_allclose(steps.value([0.0, 0.999, 1.0, 4.9, 5.0, 100.0]),
                               [0.0, 0.0, 0.2e-3, 0.2e-3, 0.5e-3, 0.5e-3])
    with pytest.raises(WaveformError, match='increase strictly'):
        StepList(steps=((1.0, 0.0), (1.0, 1.0)))


@pytest.mark.parametrize(('factory', 'match'), [
    (lambda: PeriodicWaveform(shape='pulse'), 'shape must be'),
    (lambda: PeriodicWaveform(minimum=1.0, maximum=0.0), 'maximum must be >= minimum'),
    (lambda: PeriodicWaveform(frequency=0.0), 'frequency must be finite and > 0'),
    (lambda: MultiSine(amplitudes=(1.0,)), 'equal length'),
    (lambda: Sweep(duration=-1.0), 'duration must be finite and > 0'),
    (lambda: StepList(steps=()), 'at least one'),
])
def test_rejects_bad_configs(factory, match):
    with pytest.raises(WaveformError, match=match):
        factory()


@pytest.mark.parametrize('wave', [
    MultiSine(), PeriodicWaveform('sine', phase=0.3), PeriodicWaveform('sawtooth'),
    PeriodicWaveform('square'), PeriodicWaveform('triangle', phase=0.7),
    StepList(steps=((0.0, 6.75e-3), (0.02, 18.75e-3), (0.04, 12.0e-3)), initial=6.75e-3),
], ids=lambda w: type(w).__name__ + getattr(w, 'shape', ''))
def test_one_time_gives_the_value_of_the_vectorised_waveform_bit_for_bit(wave):
    # The node evaluates one float time per block, the analysis the whole run as an array:
    # both must give the same reference, to the last bit, over a long run's block grid and
    # at times between.
    t = np.concatenate([np.arange(0, 400_000) / 32.0, np.arange(0, 2000) * 5e-5,
                        np.random.default_rng(3).uniform(-50.0, 5000.0, 50_000)])
    one = np.array([wave.value(float(x)) for x in t])
    assert all(type(wave.value(float(x))) is float for x in t[:10])
    # exact: numpy's float64 sin and cos call the C library's (numpy 2.4 has no SIMD kernel for
    # them: the same on its AVX-512, AVX2 and baseline paths); mod and + - * / are IEEE-exact
    assert np.array_equal(one, wave.value(t))
