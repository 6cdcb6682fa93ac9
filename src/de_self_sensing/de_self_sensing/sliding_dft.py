"""
Sliding single-bin impedance estimator: the windowed fit of :mod:`fft_estimator`, every sample.

Same physics and output as :class:`~de_self_sensing.fft_estimator.FftImpedanceEstimator` (tube Eq.
2-4), the window sliding by one sample: a modulated sliding DFT resynchronised exactly every
``resync_interval`` samples, then the fit's normal equations; equal to rounding at the windowed
estimator's window ends. No estimate before N samples. docs/TUBE.md, "The sliding estimator".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from scipy.special import comb

from de_self_sensing.impedance import check_integer
from de_self_sensing.impedance import check_probe_settings
from de_self_sensing.impedance import DetrendOrder
from de_self_sensing.impedance import impedance
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import judge
from de_self_sensing.impedance import NoEstimate
from de_self_sensing.impedance import paired_block
from de_self_sensing.impedance import TREND_ORDER

_NEVER = -(2**62)  # 'no non-finite sample yet', far from any stream index


@dataclasses.dataclass(frozen=True)
class SlidingDftConfig:
    """Settings of :class:`SlidingDftEstimator` (the windowed one's meaning and defaults)."""

    sample_rate: float = 1024.0  # F_s, Hz
    window: int = 64  # N, samples in the sliding window
    probe_frequency: float = 32.0  # Hz
    detrend: DetrendOrder = 'linear'  # polynomial trend fitted with the probe
    min_probe_voltage: float = 10.0  # V: a smaller probe amplitude gives no estimate
    min_probe_current: float = 1.0e-8  # A: a smaller probe amplitude gives no estimate
    max_residual_ratio: float = 0.05  # largest fit residual RMS / probe RMS
    resync_interval: int = 256  # samples between exact recomputations of the sums

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_probe_settings(name, self)
        check_integer(name, 'resync_interval', self.resync_interval)

    @property
    def omega(self) -> float:
        """Probe angular frequency, rad/s."""
        return 2.0 * math.pi * self.probe_frequency


@dataclasses.dataclass(frozen=True)
class SlidingDftResult:
    """The estimates of one block: arrays (k,) over the samples that gave one."""

    last_index: NDArray[np.int64]  # stream index of each estimate's last sample
    capacitance: NDArray[np.float64]  # F
    resistance: NDArray[np.float64]  # ohm
    voltage_amplitude: NDArray[np.float64]  # probe amplitude, V
    current_amplitude: NDArray[np.float64]  # probe amplitude, A
    last: ImpedanceEstimate | NoEstimate  # at the block's last sample
    discontinuity: NoEstimate | None = None  # the block did not follow the previous one


class _SlidingSums:
    """Sliding sums of one signal for the windowed probe-plus-trend fit."""

    def __init__(self, window: int, order: int) -> None:
        self.window = window
        self.order = order
        self.e = 0.0 + 0.0j  # sum x exp(-j phi_m)
        self.q = np.zeros(order + 1)  # sum x (m - a)^q
        self.xx = 0.0  # sum x^2

    def step(
        self,
        ext: NDArray[np.float64],
        rot: NDArray[np.complex128],
        u: NDArray[np.float64],
    ) -> tuple[NDArray[np.complex128], NDArray[np.float64], NDArray[np.float64]]:
        """
        Slide over the L new samples of ``ext`` (after the previous window's N), with
        ``rot`` = exp(-j phi_m) and ``u`` = m - a for each: S_e (L,), S_q (L, q+1), S_xx (L,).
        """
        n = self.window
        new, old = ext[n:], ext[:-n]
        d_e = new * rot[n:] - old * rot[:-n]
        s_e = self.e + np.cumsum(d_e)
        powers = np.arange(self.order + 1)
        d_q = new[:, None] * u[n:, None] ** powers - old[:, None] * u[:-n, None] ** powers
        s_q = self.q + np.cumsum(d_q, axis=0)
        s_xx = self.xx + np.cumsum(new * new - old * old)
        self.e, self.q, self.xx = s_e[-1], s_q[-1].copy(), float(s_xx[-1])
        return s_e, s_q, s_xx

    def resync(self, win: NDArray[np.float64], rot: NDArray[np.complex128],
               u: NDArray[np.float64]) -> None:
        """Recompute the sums exactly over the current window ``win``."""
        self.e = complex(np.sum(win * rot))
        self.q = np.array([np.sum(win * u**p) for p in range(self.order + 1)])
        self.xx = float(np.sum(win * win))


class SlidingDftEstimator:
    """Per-sample impedance estimates from a sliding window (the stable sliding DFT fit)."""

    def __init__(self, config: SlidingDftConfig | None = None) -> None:
        self.config = SlidingDftConfig() if config is None else config
        cfg = self.config
        self._order = TREND_ORDER[cfg.detrend]
        self._cycles_per_sample = cfg.probe_frequency / cfg.sample_rate
        self._w_d = cfg.omega / cfg.sample_rate
        # Gram matrix of the window basis [cos, sin, t^0 .. t^p], t = (k - c) / h.
        n = cfg.window
        k = np.arange(n, dtype=float)
        self._c = self._h = (n - 1) / 2.0
        t = (k - self._c) / self._h
        cols = [np.cos(self._w_d * k), np.sin(self._w_d * k)] + \
            [t**p for p in range(self._order + 1)]
        design = np.stack(cols, axis=1)
        self._gram_inv = np.linalg.inv(design.T @ design)
        self.reset()

    def reset(self) -> None:
        """Forget the window; the next block starts filling a new one."""
        n = self.config.window
        self._buf_v = np.zeros(n)  # the last N samples (zeros before the start)
        self._buf_i = np.zeros(n)
        self._next: int | None = None  # stream index of the next sample
        self._count = 0  # samples since the start
        self._anchor = 0
        self._since_sync = 0
        self._last_bad = _NEVER  # stream index of the last non-finite sample
        self._sums_v = _SlidingSums(n, self._order)
        self._sums_i = _SlidingSums(n, self._order)

    @property
    def next_index(self) -> int | None:
        """Stream index the next block must start at (None before the first block)."""
        return self._next

    def _rot(self, m: NDArray[np.int64]) -> NDArray[np.complex128]:
        """exp(-j phi_m), with phi_m reduced to one period first for precision."""
        cycles = np.mod(m * self._cycles_per_sample, 1.0)
        return np.exp(-2j * np.pi * cycles)

    def update(self, voltage: ArrayLike, current: ArrayLike, first_index: int) -> SlidingDftResult:
        """An estimate per sample with a full, valid window (else EstimatorInputError)."""
        v, i, first_index = paired_block(voltage, current, first_index)
        discontinuity = None
        if self._next is not None and first_index != self._next:
            discontinuity = NoEstimate(
                first_index - 1, f'stream discontinuity: expected index {self._next}, got '
                f'{first_index}; window restarted')
            self.reset()
        if self._next is None:
            self._next = first_index
            self._anchor = first_index - self.config.window
        step = self.config.resync_interval
        parts = [self._chunk(v[k:k + step], i[k:k + step]) for k in range(0, v.size, step)]
        ends, p_v, p_i, res_v, res_i, ok_win, count = (
            np.concatenate([part[k] for part in parts]) for k in range(7))
        cfg = self.config
        amp_v, amp_i = np.abs(p_v), np.abs(p_i)
        z, cap = impedance(p_v, p_i, cfg.omega)  # tube Eq. (3)-(4)
        with np.errstate(divide='ignore', invalid='ignore'):
            worst = np.maximum(res_v / amp_v, res_i / amp_i) * math.sqrt(2.0)
        full = count >= cfg.window
        valid = (full & ok_win & (amp_v >= cfg.min_probe_voltage)
                 & (amp_i >= cfg.min_probe_current) & ~(worst > cfg.max_residual_ratio)
                 & (z.imag < 0.0) & np.isfinite(cap))
        if not full[-1]:
            last: ImpedanceEstimate | NoEstimate = NoEstimate(
                int(ends[-1]), f'window filling: {int(count[-1])} of {cfg.window} samples')
        else:
            res = (res_v[-1:], res_i[-1:]) if math.isfinite(cfg.max_residual_ratio) \
                else (np.zeros(1), np.zeros(1))
            last = judge(cfg, ends[-1:], p_v[-1:], p_i[-1:], *res, ok_win[-1:])[0]
        return SlidingDftResult(
            last_index=ends[valid], capacitance=cap[valid], resistance=z.real[valid],
            voltage_amplitude=amp_v[valid], current_amplitude=amp_i[valid], last=last,
            discontinuity=discontinuity)

    def _chunk(self, v: NDArray[np.float64], i: NDArray[np.float64]) -> tuple:
        """
        Slide over at most ``resync_interval`` new samples; per sample: index, V and I
        phasors and residual RMS, whether the window is finite, samples seen since the start.
        """
        cfg = self.config
        n, length = cfg.window, v.size
        m = np.arange(self._next - n, self._next + length, dtype=np.int64)  # ext indices
        if self._since_sync >= cfg.resync_interval:
            self._anchor = self._next - n
            u_buf = (m[:n] - self._anchor).astype(float)
            rot_buf = self._rot(m[:n])
            self._sums_v.resync(self._buf_v, rot_buf, u_buf)
            self._sums_i.resync(self._buf_i, rot_buf, u_buf)
            self._since_sync = 0
        u = (m - self._anchor).astype(float)
        rot = self._rot(m)
        ends = m[n:]
        finite = np.isfinite(v) & np.isfinite(i)
        # Non-finite samples enter the sums as 0 and invalidate the N windows holding them.
        ext_v = np.concatenate([self._buf_v, np.where(finite, v, 0.0)])
        ext_i = np.concatenate([self._buf_i, np.where(finite, i, 0.0)])
        last_bad = np.maximum.accumulate(
            np.maximum(np.where(finite, _NEVER, ends), self._last_bad))
        self._last_bad = int(last_bad[-1])
        ok_win = ends - last_bad >= n
        p_v, res_v = self._phasor(self._sums_v.step(ext_v, rot, u), ends)
        p_i, res_i = self._phasor(self._sums_i.step(ext_i, rot, u), ends)
        self._buf_v, self._buf_i = ext_v[-n:].copy(), ext_i[-n:].copy()
        count = self._count + np.arange(1, length + 1)
        self._count += length
        self._next += length
        self._since_sync += length
        return ends, p_v, p_i, res_v, res_i, ok_win, count

    def _phasor(self, sums: tuple, ends: NDArray[np.int64]) -> tuple:
        """Probe phasors (window-start reference) and residual RMS from the sliding sums."""
        s_e, s_q, s_xx = sums
        n = self.config.window
        n0 = ends - n + 1
        big_b = np.exp(2j * np.pi * np.mod(n0 * self._cycles_per_sample, 1.0)) * s_e
        b = [big_b.real, -big_b.imag]
        d = (n0 - self._anchor).astype(float) + self._c
        for p in range(self._order + 1):
            term = np.zeros_like(d)
            for k in range(p + 1):
                term += comb(p, k, exact=True) * (-d) ** (p - k) * s_q[:, k]
            b.append(term / self._h**p)
        b_mat = np.stack(b, axis=1)  # (L, p')
        theta = b_mat @ self._gram_inv  # G symmetric
        phasor = theta[:, 0] - 1j * theta[:, 1]
        rss = s_xx - np.sum(b_mat * theta, axis=1)
        return phasor, np.sqrt(np.maximum(rss, 0.0) / n)
