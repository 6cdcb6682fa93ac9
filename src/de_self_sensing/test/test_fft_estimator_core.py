"""Tests of the windowed probe-impedance estimator on synthesised series-RC signals."""

import math

import numpy as np
import pytest

from de_self_sensing.fft_estimator import estimate_window
from de_self_sensing.fft_estimator import FftEstimatorConfig
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.impedance import EstimatorInputError
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import NoEstimate

FS = 1024.0


def synth(n, *, probe_frequency=32.0, probe=100.0, actuation='sine', resistance=1.0e5,
          noise_i=0.0, noise_v=0.0, seed=0, rise_time=5.0e-3):
    """
    Series RC driven by a 0-2 kV actuation (0.05 Hz) plus the probe, sampled at 1024 Hz.

    C follows the actuation between 0.60 and 0.63 nF. The probe current is the steady-state
    RC response at the instantaneous C (exact for constant C; dC/dt is 4e-5 of omega C); the
    actuation current is d(C v_a)/dt (R C = 60-600 us is negligible at 0.05 Hz). The square
    actuation has a first-order rise of ``rise_time`` (a real amplifier's slew).
    """
    t = np.arange(n) / FS
    f_a = 0.05
    if actuation == 'sine':
        u = 0.5 - 0.5 * np.cos(2 * np.pi * f_a * t)
        du = np.pi * f_a * np.sin(2 * np.pi * f_a * t)
    elif actuation == 'square':
        ph = np.mod(t * f_a, 1.0)
        up = ph >= 0.5
        since = np.where(up, ph - 0.5, ph) / f_a
        decay = np.exp(-since / rise_time)
        down = (~up) & (t >= 1.0 / f_a)
        u = np.where(up, 1.0 - decay, np.where(down, decay, 0.0))
        du = np.where(up, decay, np.where(down, -decay, 0.0)) / rise_time
    else:
        u = du = np.zeros(n)
    v_a, dv_a = 2000.0 * u, 2000.0 * du
    c = 0.60e-9 + 0.03e-9 * u
    dc = 0.03e-9 * du
    w = 2 * np.pi * probe_frequency
    z = resistance + 1.0 / (1j * w * c)
    v = v_a + probe * np.sin(w * t)
    i = np.real(probe * np.exp(1j * (w * t - np.pi / 2)) / z) + dc * v_a + c * dv_a
    rng = np.random.default_rng(seed)
    v = v + noise_v * rng.standard_normal(n)
    i = i + noise_i * rng.standard_normal(n)
    return v, i, c


def run(config, v, i, block=50):
    est = FftImpedanceEstimator(config)
    out = []
    for k in range(0, v.size, block):
        out += est.update(v[k:k + block], i[k:k + block], k)
    return out


def c_errors(results, c, window=64):
    """Relative C errors of the estimates against the true C at the window centre."""
    good = [r for r in results if isinstance(r, ImpedanceEstimate)]
    idx = np.array([r.last_index for r in good], dtype=float)
    truth = np.interp(idx - (window - 1) / 2.0, np.arange(c.size), c)
    return np.array([r.capacitance for r in good]) / truth - 1.0


N_SAMPLES = 20 * 1024  # 20 s: one full 0.05 Hz actuation period


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'hop': 65}, 'hop must be <= window'),
    ({'window': 16}, 'at least one probe period'),
    ({'probe_frequency': 512.0}, 'below Nyquist'),
    ({'detrend': 'cubic'}, 'detrend must be one of'),
    ({'window': 0}, 'window must be an integer'),
    ({'min_probe_voltage': -1.0}, 'min_probe_voltage'),
    ({'method': 'fft'}, 'method must be'),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(EstimatorConfigError, match=match):
        FftEstimatorConfig(**kwargs)


def test_paper_defaults_put_probe_on_bin_two():
    # tube Eq. (11): 32 Hz = (n - 1) 1024 / 64 with n - 1 = 2.
    assert FftEstimatorConfig().probe_bin == pytest.approx(2.0)


@pytest.mark.parametrize('method', ['fit', 'dft'])
def test_on_bin_without_trend_is_the_fft_bin(method):
    v, i, _ = synth(64, actuation='none', noise_i=5e-9, noise_v=0.1)
    cfg = FftEstimatorConfig(detrend='none', method=method, max_residual_ratio=math.inf)
    z = np.fft.rfft(v)[2] / np.fft.rfft(i)[2]
    est = estimate_window(v, i, cfg)
    assert est.capacitance == pytest.approx(-1.0 / (cfg.omega * z.imag), rel=1e-12)
    assert est.resistance == pytest.approx(z.real, rel=1e-9)


@pytest.mark.parametrize('resistance', [1.0e5, 1.0e6])
def test_noise_free_sine_actuation(resistance):
    v, i, c = synth(N_SAMPLES, resistance=resistance)
    results = run(FftEstimatorConfig(), v, i)
    assert all(isinstance(r, ImpedanceEstimate) for r in results)
    assert len(results) == (N_SAMPLES - 64) // 32 + 1
    err = c_errors(results, c)
    assert np.max(np.abs(err)) < 1e-4  # measured 7e-6 (window-average vs centre C)
    r_est = np.array([r.resistance for r in results])
    np.testing.assert_allclose(np.median(r_est), resistance, rtol=1e-3)


def test_noisy_error_statistics():
    # 5 nA RMS current noise, 0.1 V RMS voltage noise (MODEL_NOTES noise budget).
    v, i, c = synth(N_SAMPLES, noise_i=5e-9, noise_v=0.1, seed=7)
    err = c_errors(run(FftEstimatorConfig(), v, i), c)
    assert np.std(err) < 3e-4  # measured 2.0e-4
    assert abs(np.mean(err)) < 3e-5  # unbiased: measured ~5e-6
    assert np.max(np.abs(err)) < 1.2e-3  # measured 7e-4


@pytest.mark.parametrize(('cfg', 'low', 'high'), [
    # The paper's plain FFT bin: the 0-2 kV ramp leaks ~3 % into V.
    (FftEstimatorConfig(detrend='none'), 2e-2, 5e-2),
    # A Hann taper on both V and I cancels the leakage in Z only partly.
    (FftEstimatorConfig(detrend='none', taper='hann'), 5e-3, 2e-2),
    # Detrend first, then DFT: the detrend removes part of the probe too -> ~18 % bias.
    (FftEstimatorConfig(detrend='linear', method='dft'), 0.1, 0.25),
    # Joint fit of probe and linear trend: exact up to the ramp's curvature.
    (FftEstimatorConfig(detrend='linear'), 0.0, 1e-4),
    (FftEstimatorConfig(detrend='quadratic'), 0.0, 1e-5),
])
def test_trend_leakage_of_sine_actuation(cfg, low, high):
    cfg = FftEstimatorConfig(**{**cfg.__dict__, 'max_residual_ratio': math.inf})
    v, i, c = synth(N_SAMPLES)
    worst = np.max(np.abs(c_errors(run(cfg, v, i), c)))
    assert low <= worst < high


def test_square_steps_bias_without_detrend_and_are_rejected_with_it():
    v, i, c = synth(2 * N_SAMPLES, actuation='square')
    plain = run(FftEstimatorConfig(detrend='none', max_residual_ratio=math.inf), v, i)
    assert np.max(np.abs(c_errors(plain, c))) > 1.0  # windows across a 2 kV step
    guarded = run(FftEstimatorConfig(), v, i)
    rejected = [r for r in guarded if isinstance(r, NoEstimate)]
    assert 3 <= len(rejected) <= 20  # 3 steps in 40 s, a few windows each
    assert all('transient' in r.reason or 'capacitive' in r.reason for r in rejected)
    assert np.max(np.abs(c_errors(guarded, c))) < 5e-3  # the slew's tail: measured 4e-3


def test_off_bin_probe_31_hz():
    # 31 Hz in 64 samples at 1024 Hz is bin 1.94: not periodic in the window.
    v, i, c = synth(N_SAMPLES, probe_frequency=31.0, actuation='none')
    rect = run(FftEstimatorConfig(probe_frequency=31.0, detrend='none', method='dft'), v, i)
    hann = run(FftEstimatorConfig(probe_frequency=31.0, detrend='none', method='dft',
                                  taper='hann'), v, i)
    err_rect = np.abs(c_errors(rect, c))
    err_hann = np.abs(c_errors(hann, c))
    # The negative-frequency image leaks differently into V and I: the ratio is biased,
    # by an amount that depends on the probe phase at the window start.
    assert 0.03 < np.max(err_rect) < 0.1  # measured 6.4 %
    assert np.max(err_hann) < 1e-2  # measured 0.45 %
    v, i, c = synth(N_SAMPLES, probe_frequency=31.0)
    fit = run(FftEstimatorConfig(probe_frequency=31.0), v, i)
    assert np.max(np.abs(c_errors(fit, c))) < 1e-4  # the fit models the image: exact


def test_zero_probe_gives_reasons_not_nan():
    v, i, _ = synth(4096, probe=0.0, noise_i=5e-9, noise_v=0.1)
    results = run(FftEstimatorConfig(), v, i)
    assert results and all(isinstance(r, NoEstimate) for r in results)
    assert all('probe voltage amplitude' in r.reason for r in results)


def test_open_circuit_current_gives_no_estimate():
    v, _, _ = synth(64)
    result = estimate_window(v, np.zeros(64))
    assert isinstance(result, NoEstimate)
    assert 'probe current amplitude' in result.reason


def test_non_finite_window_gives_no_estimate():
    v, i, _ = synth(64)
    v[10] = np.nan
    result = estimate_window(v, i, last_index=99)
    assert isinstance(result, NoEstimate) and result.last_index == 99
    assert 'non-finite' in result.reason


def test_block_size_does_not_change_results():
    v, i, _ = synth(3000, noise_i=5e-9, noise_v=0.1)
    one_block = run(FftEstimatorConfig(), v, i, block=3000)
    single = run(FftEstimatorConfig(), v, i, block=1)
    rng = np.random.default_rng(3)
    est = FftImpedanceEstimator()
    ragged, k = [], 0
    while k < v.size:
        n = int(rng.integers(1, 200))
        ragged += est.update(v[k:k + n], i[k:k + n], k)
        k += n
    assert [r.last_index for r in one_block] == list(range(63, 3000, 32))
    for other in (single, ragged):
        assert [r.last_index for r in other] == [r.last_index for r in one_block]
        np.testing.assert_allclose([r.capacitance for r in other],
                                   [r.capacitance for r in one_block], rtol=1e-12)


def test_stream_gap_restarts_windowing():
    v, i, _ = synth(400)
    est = FftImpedanceEstimator()
    est.update(v[:100], i[:100], 0)
    out = est.update(v[150:300], i[150:300], 150)
    assert isinstance(out[0], NoEstimate) and 'discontinuity' in out[0].reason
    assert [r.last_index for r in out[1:]] == [150 + 63, 150 + 95, 150 + 127]


def test_input_errors():
    est = FftImpedanceEstimator()
    with pytest.raises(EstimatorInputError, match='non-empty and equal'):
        est.update(np.zeros(3), np.zeros(4), 0)
    with pytest.raises(EstimatorInputError, match='shape'):
        estimate_window(np.zeros(10), np.zeros(10))


def test_startup_gives_a_short_window_estimate_in_the_first_block():
    fs, c_true = 1024.0, 620e-12
    n = np.arange(128)
    w = 2 * np.pi * 32.0
    v = 1000.0 + 100.0 * np.sin(w * n / fs)
    i = 100.0 * w * c_true * np.cos(w * n / fs)  # ideal capacitor, R = 0
    est = FftImpedanceEstimator(FftEstimatorConfig(startup=True))
    first = est.update(v[:32], i[:32], 0)
    assert [r.last_index for r in first] == [31]
    assert abs(first[0].capacitance / c_true - 1.0) < 1e-9
    later = est.update(v[32:], i[32:], 32)
    # Then the paper's 64-sample windows every 32 samples, no more short ones.
    assert [r.last_index for r in later] == [63, 95, 127]
    plain = FftImpedanceEstimator(FftEstimatorConfig(startup=False))
    assert plain.update(v[:32], i[:32], 0) == []


def test_block_steps_remove_the_bias_of_a_staircase_command():
    # A 0.05 Hz 0-2 kV sine commanded per 32-sample block is a staircase of ~10 V steps;
    # the ideal capacitor's current has the probe only (the step charge falls between samples).
    fs, c_true, w = 1024.0, 620e-12, 2 * np.pi * 32.0
    n = np.arange(64 * 40)
    block_start = (n // 32) * 32
    actuation = 1000.0 - 1000.0 * np.cos(2 * np.pi * 0.05 * (2.0 + block_start / fs))
    v = actuation + 100.0 * np.sin(w * n / fs)
    i = 100.0 * w * c_true * np.cos(w * n / fs)

    def worst_error(block_steps: bool) -> float:
        est = FftImpedanceEstimator(FftEstimatorConfig(block_steps=block_steps))
        results = []
        for k in range(0, n.size, 32):
            results += est.update(v[k:k + 32], i[k:k + 32], k)
        return max(abs(r.capacitance / c_true - 1.0) for r in results)

    assert worst_error(False) > 5e-3  # the linear trend alone is biased by the steps
    assert worst_error(True) < 1e-9


def test_a_lockstep_window_is_estimate_window_to_the_last_bit():
    # The stream's one window per block (the lockstep's block = hop) is computed apart from
    # the batch: it must give estimate_window's result bit for bit, also for windows whose
    # transient puts the residual ratio within 1e-12 of max_residual_ratio, either side.
    v, i, _ = synth(64, noise_i=5e-9, noise_v=0.1)
    step = (np.arange(64) >= 40).astype(float)  # a step inside the window, not at a block

    def verdict(size):
        return isinstance(estimate_window(v + size * step, i, last_index=63), ImpedanceEstimate)

    passes, fails = 0.0, 100.0
    assert verdict(passes) and not verdict(fails)
    while fails - passes > 1e-12 * fails:
        mid = 0.5 * (passes + fails)
        passes, fails = (mid, fails) if verdict(mid) else (passes, mid)
    bad = v.copy()
    bad[5] = np.inf
    cases = [(v, i), (v + passes * step, i), (v + fails * step, i), (bad, i),
             (v - 100.0 * np.sin(2 * np.pi * 32.0 * np.arange(64) / FS), i),  # probe removed
             (v, np.zeros(64)), (v, -i)]  # open circuit, not capacitive
    for config in (FftEstimatorConfig(), FftEstimatorConfig(max_residual_ratio=math.inf),
                   FftEstimatorConfig(min_probe_voltage=0.0, min_probe_current=0.0)):
        for cv, ci in cases:
            est = FftImpedanceEstimator(config)
            assert est.update(cv[:32], ci[:32], 0) == []
            assert est.update(cv[32:], ci[32:], 32) == [
                estimate_window(cv, ci, config, last_index=63)]
