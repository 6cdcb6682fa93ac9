"""Tube tube Eq. 2-4 (de_self_sensing.impedance): a known series RC comes back from its phasors."""

import math

import numpy as np
import pytest

from de_self_sensing.impedance import check_probe_settings
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.impedance import impedance
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import judge
from de_self_sensing.impedance import judge_window
from de_self_sensing.impedance import NoEstimate


class _Probe:
    """The settings judge and check_probe_settings read (the paper's: 32 Hz at 1024 Hz)."""

    sample_rate = 1024.0
    window = 64
    probe_frequency = 32.0
    detrend = 'linear'
    min_probe_voltage = 10.0
    min_probe_current = 1e-8
    max_residual_ratio = 0.05
    omega = 2.0 * math.pi * 32.0


def test_a_series_rc_comes_back_from_its_phasors():
    # 1 nF in series with 10 kOhm at 32 Hz: X_C = 1 / (2 pi 32 1e-9) = 4.97 MOhm
    omega = 2.0 * math.pi * 32.0
    i = np.array([12.4e-6 * np.exp(0.3j)])
    v = i * (10e3 + 1.0 / (1j * omega * 1e-9))
    z, cap = impedance(v, i, omega)
    assert cap[0] == pytest.approx(1e-9, rel=1e-12)
    assert z[0].real == pytest.approx(10e3, rel=1e-9)
    assert -z[0].imag == pytest.approx(4.9736e6, rel=1e-4)


def test_judge_gives_an_estimate_or_names_what_is_missing():
    omega = _Probe.omega
    i = np.array([12.4e-6, 12.4e-6, 1e-10, 12.4e-6, 12.4e-6], dtype=complex)
    v = i / (1j * omega * 1e-9)
    v[1] = 1.0  # probe voltage 1 V: below min_probe_voltage
    v[4] = -v[4]  # an inductive-looking impedance
    res = np.zeros(5)
    res[3] = 10.0  # a transient: residual RMS 10 V against a ~62 V probe RMS
    out = judge(_Probe, np.arange(5), v, i, res, np.zeros(5), np.ones(5, dtype=bool))
    assert isinstance(out[0], ImpedanceEstimate)
    assert out[0].capacitance == pytest.approx(1e-9, rel=1e-12)
    assert 'below min_probe_voltage' in out[1].reason
    assert isinstance(out[2], NoEstimate)  # 1e-10 A: probe voltage 0.5 V, too small as well
    assert 'max_residual_ratio' in out[3].reason
    assert 'not capacitive' in out[4].reason
    bad = judge(_Probe, np.arange(1), v[:1], i[:1], res[:1], res[:1], np.zeros(1, dtype=bool))
    assert 'non-finite' in bad[0].reason


def test_probe_settings_are_checked_by_name():
    class Short(_Probe):
        window = 16  # half a probe period at 32 Hz / 1024 Hz

    with pytest.raises(EstimatorConfigError, match='Short.window must hold at least one probe'):
        check_probe_settings('Short', Short)


def test_one_window_in_floats_is_judge_to_the_last_bit():
    # Phasors over twelve decades, both signs of Im Z, amplitudes and residuals on both sides
    # of the thresholds: judge_window gives judge's estimate bit for bit, None for its
    # NoEstimate.
    rng = np.random.default_rng(7)
    n = 20_000

    def phasors(scale):
        return scale * 10.0 ** rng.uniform(-6, 6, n) * np.exp(2j * math.pi * rng.random(n))

    i = phasors(12.4e-6)
    v = phasors(62.0)
    res_v = 62.0 * 10.0 ** rng.uniform(-4, 1, n) * rng.random(n)
    res_i = np.abs(i) * 10.0 ** rng.uniform(-4, 0, n)
    amp_v, amp_i = np.abs(v), np.abs(i)
    out = judge(_Probe, np.arange(n), v, i, res_v, res_i, np.ones(n, dtype=bool))
    floats = [judge_window(_Probe, k, complex(v[k]), complex(i[k]), float(amp_v[k]),
                           float(amp_i[k]), float(res_v[k]), float(res_i[k]))
              for k in range(n)]
    valid = [isinstance(r, ImpedanceEstimate) for r in out]
    assert 0.05 * n < sum(valid) < 0.95 * n  # both verdicts are exercised
    # exact: + - * / in one order (IEEE-rounded alike, SIMD or not); numpy's abs given to both
    assert [r if ok else None for r, ok in zip(out, valid)] == floats


def test_one_window_with_a_margin_leaves_the_limit_to_judge():
    omega = _Probe.omega
    i = 12.4e-6 + 0j
    v = i / (1j * omega * 1e-9)
    rms_v = abs(v) / math.sqrt(2.0)
    just_below = 0.05 * (1.0 - 1e-12) * rms_v  # passes judge's check
    args = (_Probe, 63, v, i, abs(v), abs(i))
    assert isinstance(judge_window(*args, just_below, 0.0), ImpedanceEstimate)
    assert judge_window(*args, just_below, 0.0, margin=1e-9) is None
    assert isinstance(judge_window(*args, 0.05 * (1.0 - 1e-8) * rms_v, 0.0, margin=1e-9),
                      ImpedanceEstimate)
