"""Tests of the sliding single-bin estimator against the windowed one."""

import numpy as np
import pytest

from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.impedance import EstimatorInputError
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import NoEstimate
from de_self_sensing.sliding_dft import SlidingDftConfig
from de_self_sensing.sliding_dft import SlidingDftEstimator

FS = 1024.0
W = 2 * np.pi * 32.0


def synth(n, *, capacitance=None, resistance=1.0e5, probe=100.0, noise_i=5e-9, noise_v=0.1,
          seed=0, actuation=True):
    """
    Series RC with the 32 Hz / 100 V probe on a 0-2 kV, 0.05 Hz sine (see the FFT tests).

    :param capacitance: C per sample, F (default: 0.60-0.63 nF following the actuation).
    """
    t = np.arange(n) / FS
    u = 0.5 - 0.5 * np.cos(2 * np.pi * 0.05 * t) if actuation else np.zeros(n)
    du = np.pi * 0.05 * np.sin(2 * np.pi * 0.05 * t) if actuation else np.zeros(n)
    c = 0.60e-9 + 0.03e-9 * u if capacitance is None else np.asarray(capacitance)
    z = resistance + 1.0 / (1j * W * c)
    v = 2000.0 * u + probe * np.sin(W * t)
    i = np.real(probe * np.exp(1j * (W * t - np.pi / 2)) / z) + c * 2000.0 * du
    rng = np.random.default_rng(seed)
    return v + noise_v * rng.standard_normal(n), i + noise_i * rng.standard_normal(n), c


def feed_sliding(est, v, i, rng=None, block=32):
    results, k = [], 0
    while k < v.size:
        n = int(rng.integers(1, 300)) if rng is not None else block
        results.append(est.update(v[k:k + n], i[k:k + n], k))
        k += n
    return results


def test_config_rejects_bad_values():
    with pytest.raises(EstimatorConfigError, match='resync_interval must be an integer'):
        SlidingDftConfig(resync_interval=0)
    with pytest.raises(EstimatorConfigError, match='below Nyquist'):
        SlidingDftConfig(probe_frequency=600.0)


def test_matches_windowed_fit_at_its_window_ends():
    v, i, _ = synth(30_000)
    results = feed_sliding(SlidingDftEstimator(), v, i, rng=np.random.default_rng(2))
    idx = np.concatenate([r.last_index for r in results])
    cap = np.concatenate([r.capacitance for r in results])
    res = np.concatenate([r.resistance for r in results])
    assert np.array_equal(idx, np.arange(63, 30_000))  # one estimate per sample
    windowed = []
    est = FftImpedanceEstimator()
    for k in range(0, v.size, 100):
        windowed += est.update(v[k:k + 100], i[k:k + 100], k)
    at = np.array([r.last_index for r in windowed]) - 63
    np.testing.assert_allclose(cap[at], [r.capacitance for r in windowed], rtol=1e-10)
    np.testing.assert_allclose(res[at], [r.resistance for r in windowed], rtol=1e-6)


def test_stationary_capacitance_agrees_with_fft():
    c_true = 0.615e-9
    v, i, _ = synth(8192, capacitance=np.full(8192, c_true), actuation=False, seed=5)
    sliding = feed_sliding(SlidingDftEstimator(), v, i)
    c_sliding = np.concatenate([r.capacitance for r in sliding])
    windowed = FftImpedanceEstimator().update(v, i, 0)
    c_fft = np.array([r.capacitance for r in windowed])
    assert np.mean(c_sliding) == pytest.approx(np.mean(c_fft), rel=5e-5)
    assert np.mean(c_sliding) == pytest.approx(c_true, rel=5e-5)
    assert np.std(c_sliding / c_true) < 3e-4  # same per-window noise as the FFT (2e-4)


def test_latency_to_a_capacitance_step():
    # C steps 0.60 -> 0.63 nF at sample 1025, one sample after the windowed grid would see a
    # window free of the old value.
    n, step = 4096, 1025
    c = np.where(np.arange(n) >= step, 0.63e-9, 0.60e-9)
    v, i, _ = synth(n, capacitance=c, actuation=False, noise_i=0.0, noise_v=0.0)

    def first_settled(indices, caps):
        ok = (indices >= step) & (np.abs(caps / 0.63e-9 - 1.0) < 1e-6)
        return int(indices[ok][0])

    sliding = feed_sliding(SlidingDftEstimator(), v, i)
    s_idx = np.concatenate([r.last_index for r in sliding])
    s_cap = np.concatenate([r.capacitance for r in sliding])
    windowed = FftImpedanceEstimator().update(v, i, 0)
    f_idx = np.array([r.last_index for r in windowed])
    f_cap = np.array([r.capacitance for r in windowed])
    sliding_latency = first_settled(s_idx, s_cap) - step  # samples
    fft_latency = first_settled(f_idx, f_cap) - step
    assert sliding_latency == 63  # the window: 61.5 ms
    assert fft_latency == 63 + 31  # plus the hop grid's hold: 91.8 ms


def test_long_run_stays_exact_with_resync():
    v, i, _ = synth(200_000, seed=11)
    sliding = feed_sliding(SlidingDftEstimator(), v, i, block=1000)
    tail = sliding[-1]
    window_v, window_i = v[-64:], i[-64:]
    reference = FftImpedanceEstimator().update(window_v, window_i, 200_000 - 64)[0]
    assert tail.last.capacitance == pytest.approx(reference.capacitance, rel=1e-10)


def test_window_filling_and_zero_probe():
    v, i, _ = synth(40)
    first = SlidingDftEstimator().update(v, i, 0)
    assert first.last_index.size == 0
    assert isinstance(first.last, NoEstimate) and 'window filling' in first.last.reason
    v, i, _ = synth(500, probe=0.0)
    off = SlidingDftEstimator().update(v, i, 0)
    assert off.capacitance.size == 0
    assert 'probe voltage amplitude' in off.last.reason


def test_non_finite_sample_blanks_exactly_one_window_length():
    v, i, _ = synth(600)
    i[300] = np.nan
    out = SlidingDftEstimator().update(v, i, 0)
    missing = np.setdiff1d(np.arange(63, 600), out.last_index)
    assert np.array_equal(missing, np.arange(300, 364))
    assert isinstance(out.last, ImpedanceEstimate)


def test_stream_gap_restarts_the_window():
    v, i, _ = synth(400)
    est = SlidingDftEstimator()
    est.update(v[:100], i[:100], 0)
    out = est.update(v[200:400], i[200:400], 200)
    assert out.discontinuity is not None and 'discontinuity' in out.discontinuity.reason
    assert out.last_index[0] == 200 + 63
    with pytest.raises(EstimatorInputError, match='first_index'):
        est.update(v[:3], i[:3], -1)


@pytest.mark.parametrize('make', [
    lambda: FftImpedanceEstimator(), lambda: SlidingDftEstimator()], ids=['windowed', 'sliding'])
@pytest.mark.parametrize('first', [2**63 - 8, 2**64 - 64])
def test_an_index_beyond_the_int64_arithmetic_is_an_input_error(make, first):
    # a uint64 first_index may be near 2^64: one line (EstimatorInputError), not an
    # OverflowError out of numpy's int64 window arithmetic
    est = make()
    with pytest.raises(EstimatorInputError, match='beyond stream index 2\\^61'):
        est.update(np.zeros(32), np.zeros(32), first)
    assert est.next_index is None  # nothing was taken in
