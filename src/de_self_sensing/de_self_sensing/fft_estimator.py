"""
Windowed impedance estimation at the probing frequency (the tube paper's FFT self-sensing).

Tube paper Sec. III-B: ``Z = V / I = R + 1 / (j omega C)`` from the probe phasors (tube Eq. 2-4,
:mod:`de_self_sensing.impedance`), windows of N samples every ``hop`` (paper: 64 every 32 at 1024
Hz, tube Eq. 11). ``method='fit'``: joint least squares of probe and trend (the FFT bin on a bin
centre without trend); ``'dft'``: detrend + DFT. A window gives an :class:`ImpedanceEstimate` or a
:class:`NoEstimate` with its reason, never NaN. docs/TUBE.md, "The estimators".
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
from numpy.lib.stride_tricks import sliding_window_view

from de_self_sensing.impedance import check_integer
from de_self_sensing.impedance import check_probe_settings
from de_self_sensing.impedance import DetrendOrder
from de_self_sensing.impedance import EstimatorConfigError
from de_self_sensing.impedance import EstimatorInputError
from de_self_sensing.impedance import ImpedanceEstimate
from de_self_sensing.impedance import judge
from de_self_sensing.impedance import judge_window
from de_self_sensing.impedance import NoEstimate
from de_self_sensing.impedance import paired_block
from de_self_sensing.impedance import TREND_ORDER


@dataclasses.dataclass(frozen=True)
class FftEstimatorConfig:
    """Windowing and probe settings of :class:`FftImpedanceEstimator` (the paper's, Sec. III-B)."""

    sample_rate: float = 1024.0  # F_s, Hz
    window: int = 64  # N, samples per window (tube Eq. 11)
    hop: int = 32  # samples between window starts (50 % overlap)
    probe_frequency: float = 32.0  # F_n, Hz (tube Eq. 11, n - 1 = 2)
    detrend: DetrendOrder = 'linear'  # the polynomial trend removed with the probe
    method: Literal['fit', 'dft'] = 'fit'  # joint least squares, or detrend + DFT bin
    taper: Literal['rectangular', 'hann'] = 'rectangular'  # the fit's or DFT's weights
    min_probe_voltage: float = 10.0  # V: a smaller probe amplitude gives no estimate
    min_probe_current: float = 1.0e-8  # A: a smaller probe amplitude gives no estimate
    max_residual_ratio: float = 0.05  # RMS residual / probe RMS above which: a transient
    startup: bool = False  # also estimate from one probe period before the first full window
    block_steps: bool = False  # fit a step at each block start (a command held per block)

    def __post_init__(self) -> None:
        name = type(self).__name__
        check_integer(name, 'hop', self.hop)
        check_probe_settings(name, self)
        if self.hop > self.window:
            msg = f'{name}.hop must be <= window ({self.window}), got {self.hop}'
            raise EstimatorConfigError(msg)
        if self.method not in ('fit', 'dft'):
            msg = f"{name}.method must be 'fit' or 'dft', got {self.method!r}"
            raise EstimatorConfigError(msg)
        if self.taper not in ('rectangular', 'hann'):
            msg = f"{name}.taper must be 'rectangular' or 'hann', got {self.taper!r}"
            raise EstimatorConfigError(msg)

    @property
    def omega(self) -> float:
        """Probe angular frequency, rad/s."""
        return 2.0 * math.pi * self.probe_frequency

    @property
    def probe_bin(self) -> float:
        """Probe frequency in FFT bins, F_n N / F_s (tube Eq. 11: n - 1 = 2 for the paper)."""
        return self.probe_frequency * self.window / self.sample_rate


# Relative margin of the transient check below which a residual passes whatever the summation
# order of its squares (which changes the sum by ~1e-14 of it), and the least sum of squares
# that bound holds for (each square's underflow adds up to 2^-1074).
_RESIDUAL_MARGIN = 1e-9
_NO_UNDERFLOW = 1e-290


@dataclasses.dataclass(frozen=True)
class _WindowOperators:
    """Precomputed linear maps of one window (length N) for a configuration."""

    phasor: NDArray[np.complex128]  # (N,): P = phasor @ x, x ~ Re(P exp(j w m))
    residual: NDArray[np.float64]  # (N, N): x - fitted(probe + trend) = residual @ x
    residual_t: NDArray[np.float64]  # residual.T (a view): rows of windows @ residual_t


@functools.lru_cache(maxsize=64)
def _window_operators(config: FftEstimatorConfig, steps: tuple[int, ...] = ()) -> _WindowOperators:
    """The phasor functional and residual projector, with unit steps at ``steps`` (1 .. N-1)."""
    n = config.window
    m = np.arange(n, dtype=float)
    w_d = config.omega / config.sample_rate  # rad/sample
    if config.taper == 'hann':
        # Periodic Hann (the DFT-even form, sum = N/2) keeps an on-bin probe exact.
        weights = 0.5 - 0.5 * np.cos(2.0 * np.pi * m / n)
    else:
        weights = np.ones(n)
    # Trend basis in t in [-1, 1] for conditioning.
    t = (m - (n - 1) / 2.0) / ((n - 1) / 2.0)
    order = TREND_ORDER[config.detrend]
    trend = np.stack([t**q for q in range(order + 1)], axis=1) if order >= 0 \
        else np.zeros((n, 0))
    if steps:
        trend = np.concatenate(
            [trend, np.stack([(m >= k).astype(float) for k in steps], axis=1)], axis=1)
    probe = np.stack([np.cos(w_d * m), np.sin(w_d * m)], axis=1)
    design = np.concatenate([probe, trend], axis=1)  # (N, 2 + order + 1)
    # Weighted least squares via sqrt-weights (Hann weights are 0 at m = 0: lstsq copes).
    sw = np.sqrt(weights)[:, None]
    estimator = np.linalg.pinv(sw * design) * sw[:, 0][None, :]  # (p, N)
    residual = np.eye(n) - design @ np.linalg.pinv(design)
    if config.method == 'fit':
        phasor = estimator[0] - 1j * estimator[1]
    else:
        detrended = (np.eye(n) - trend @ np.linalg.pinv(trend) if trend.shape[1] > 0
                      else np.eye(n))
        kernel = weights * np.exp(-1j * w_d * m) * (2.0 / weights.sum())
        phasor = kernel @ detrended
    return _WindowOperators(phasor=phasor.astype(np.complex128), residual=residual,
                            residual_t=residual.T)


def _estimate_windows(
    config: FftEstimatorConfig,
    ops: _WindowOperators,
    v_win: NDArray[np.float64],
    i_win: NDArray[np.float64],
    last_index: NDArray[np.int64],
) -> list[ImpedanceEstimate | NoEstimate]:
    """Estimate from stacked windows (M, N) of voltage and current."""
    m = v_win.shape[0]
    both = np.concatenate([v_win, i_win])  # (2M, N): one pass of each operator for V and I
    finite_rows = np.isfinite(both).all(axis=1)
    finite = finite_rows[:m] & finite_rows[m:]
    if not finite.all():
        both = np.where(np.concatenate([finite, finite])[:, None], both, 0.0)
    p = both @ ops.phasor
    p_v, p_i = p[:m], p[m:]
    if math.isinf(config.max_residual_ratio):
        res_v = res_i = np.zeros(len(last_index))
    else:
        r = both @ ops.residual_t
        res = np.sqrt(np.einsum('ij,ij->i', r, r) / both.shape[1])
        res_v, res_i = res[:m], res[m:]
    return judge(config, last_index, p_v, p_i, res_v, res_i, finite)


def estimate_window(
    voltage: ArrayLike,
    current: ArrayLike,
    config: FftEstimatorConfig | None = None,
    *,
    last_index: int | None = None,
) -> ImpedanceEstimate | NoEstimate:
    """
    C and R from one window of terminal voltage (V) and current (A), ``config.window`` long,
    its last sample at ``last_index`` (offline use); :raises EstimatorInputError: other lengths.
    """
    config = FftEstimatorConfig() if config is None else config
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    if v.shape != (config.window,) or i.shape != (config.window,):
        msg = (f'estimate_window needs voltage and current of shape ({config.window},), got '
               f'{v.shape} and {i.shape}')
        raise EstimatorInputError(msg)
    idx = config.window - 1 if last_index is None else int(last_index)
    return _estimate_windows(config, _window_operators(config), v[None, :], i[None, :],
                             np.array([idx], dtype=np.int64))[0]


class FftImpedanceEstimator:
    """Streaming windowed estimator: one result per hop, windows aligned to its first sample."""
    # one preallocated sample buffer and work arrays: no array allocated per block

    def __init__(self, config: FftEstimatorConfig | None = None) -> None:
        self.config = FftEstimatorConfig() if config is None else config
        cfg = self.config
        self._ops = _window_operators(cfg)
        self._ops_by_steps: dict[tuple[int, ...], _WindowOperators] = {}
        self._check_residual = not math.isinf(cfg.max_residual_ratio)
        n = cfg.window
        # the buffered stream: columns _off .. _off + _len - 1 of _buf (moved to the front
        # when the end is reached, grown for a block longer than the free space)
        self._buf = np.empty((2, 8 * n))
        self._pair = np.zeros((2, n), dtype=np.complex128)  # one window, V and I as complex
        self._pair_real = self._pair.real
        self._phasors = np.empty(2, dtype=np.complex128)  # P_V, P_I of that window
        self._amplitudes = np.empty(2)  # |P_V|, |P_I|
        self._residual = np.empty((2, n))  # its V and I after the fit (probe + trend)
        self._residual_sq = np.empty(2)  # their sums of squares
        self.reset()

    def reset(self) -> None:
        """Forget buffered samples; the next block starts a new window sequence."""
        self._off = 0  # buffer column of the stream index _buf_start
        self._len = 0  # samples buffered
        self._buf_start: int | None = None  # stream index of the first buffered sample
        self._next_end = 0  # stream index of the next window's last sample
        self._startup_end = 0  # stream index of the next start-up (short) window's last sample
        self._first_full_end = 0  # stream index of the first full window's last sample
        self._block_starts: list[int] = []  # first indices of the buffered blocks

    @property
    def next_index(self) -> int | None:
        """Stream index the next block must start at (None before the first block)."""
        return None if self._buf_start is None else self._buf_start + self._len

    def update(
        self, voltage: ArrayLike, current: ArrayLike, first_index: int
    ) -> list[ImpedanceEstimate | NoEstimate]:
        """
        One block of voltage (V) and current (A) from stream index ``first_index``: the
        results of the windows it completes, in stream order; a gap adds a
        :class:`NoEstimate` and restarts the windowing (:raises EstimatorInputError: bad block).
        """
        v, i, first_index = paired_block(voltage, current, first_index)
        out: list[ImpedanceEstimate | NoEstimate] = []
        if self._buf_start is not None and first_index != self._buf_start + self._len:
            out.append(NoEstimate(
                first_index - 1, f'stream discontinuity: expected index '
                f'{self._buf_start + self._len}, got {first_index}; windowing restarted'))
            self.reset()
        if self._buf_start is None:
            self._buf_start = first_index
            self._next_end = first_index + self.config.window - 1
            self._first_full_end = self._next_end
            self._startup_end = (first_index + self.config.hop - 1 if self.config.startup
                                 else self._next_end)
        self._append(v, i)
        self._block_starts.append(first_index)
        if self._startup_end < self._first_full_end:
            out.extend(self._startup_windows())
        if self._buf_start + self._len > self._next_end:
            out.extend(self._drain())
        return out

    def _append(self, v: NDArray[np.float64], i: NDArray[np.float64]) -> None:
        """Copy one block behind the buffered samples."""
        n = v.size
        end = self._off + self._len
        if end + n > self._buf.shape[1]:
            buf = self._buf
            if self._len + n > buf.shape[1]:
                buf = np.empty((2, 2 * (self._len + n)))
            buf[:, :self._len] = self._buf[:, self._off:end]
            self._buf, self._off, end = buf, 0, self._len
        self._buf[0, end:end + n] = v
        self._buf[1, end:end + n] = i
        self._len += n

    def _startup_windows(self) -> list[ImpedanceEstimate | NoEstimate]:
        """Short windows from the stream start to each hop end before the first full window."""
        cfg = self.config
        out: list[ImpedanceEstimate | NoEstimate] = []
        last = self._buf_start + self._len - 1
        # Nothing is dropped from the buffer before the first full window: column _off is
        # the start.
        v = self._buf[0, self._off:]
        i = self._buf[1, self._off:]
        while self._startup_end < self._first_full_end and self._startup_end <= last:
            n = self._startup_end - self._buf_start + 1
            try:
                short = dataclasses.replace(cfg, window=n, hop=n, startup=False)
            except EstimatorConfigError:  # less than a probe period, or too short to detrend
                short = None
            if short is not None:
                out.extend(_estimate_windows(
                    short, _window_operators(short), v[None, :n], i[None, :n],
                    np.array([self._startup_end], dtype=np.int64)))
            self._startup_end += cfg.hop
        return out

    def _drain(self) -> list[ImpedanceEstimate | NoEstimate]:
        """Estimate every complete window in the buffer and drop samples no longer needed."""
        n, hop = self.config.window, self.config.hop
        count = (self._buf_start + self._len - 1 - self._next_end) // hop + 1
        first_start = self._off + self._next_end - n + 1 - self._buf_start  # buffer column
        if count == 1:  # the lockstep case (block = hop)
            out = [self._estimate_one(self._buf[:, first_start:first_start + n])]
        else:
            ends = np.arange(self._next_end, self._next_end + count * hop, hop, dtype=np.int64)
            end = self._off + self._len
            v_win = sliding_window_view(self._buf[0, first_start:end], n)[::hop][:count]
            i_win = sliding_window_view(self._buf[1, first_start:end], n)[::hop][:count]
            if self.config.block_steps:
                out = self._estimate_with_steps(v_win, i_win, ends)
            else:
                out = _estimate_windows(self.config, self._ops, v_win, i_win, ends)
        self._next_end += count * hop
        keep_from = self._next_end - n + 1 - self._buf_start
        self._off += keep_from
        self._len -= keep_from
        self._buf_start += keep_from
        self._block_starts = [b for b in self._block_starts if b > self._buf_start]
        return out

    def _steps_in(self, end: int) -> tuple[int, ...]:
        """Positions in the window ending at ``end`` of the block starts inside it."""
        begin = end - self.config.window + 1
        return tuple([b - begin for b in self._block_starts if begin < b <= end])

    def _step_operators(self, steps: tuple[int, ...]) -> _WindowOperators:
        ops = self._ops_by_steps.get(steps)
        if ops is None:
            ops = self._ops_by_steps[steps] = _window_operators(self.config, steps)
        return ops

    def _estimate_one(self, window: NDArray[np.float64]) -> ImpedanceEstimate | NoEstimate:
        """The window (2, N) of V and I ending at ``_next_end``, as _estimate_windows does it."""
        # The same complex product as there; the residual's sum of squares is a dot product,
        # not the einsum: the two orders differ by <= ~2 n 2^-53 of the sum, so a window more
        # than _RESIDUAL_MARGIN below the limit passes with either; any other window goes
        # through _estimate_windows for the exact verdict and its reason.
        cfg = self.config
        end = self._next_end
        ops = self._step_operators(self._steps_in(end)) if cfg.block_steps else self._ops
        if math.isfinite(window.sum()):  # a non-finite sample makes the sum inf or nan
            np.copyto(self._pair_real, window)
            np.matmul(self._pair, ops.phasor, out=self._phasors)
            np.abs(self._phasors, out=self._amplitudes)
            res_v = res_i = 0.0
            if self._check_residual:
                np.matmul(window, ops.residual_t, out=self._residual)
                np.vecdot(self._residual, self._residual, out=self._residual_sq)
                sq_v, sq_i = self._residual_sq.tolist()
                if sq_v >= _NO_UNDERFLOW and sq_i >= _NO_UNDERFLOW:
                    res_v, res_i = math.sqrt(sq_v / cfg.window), math.sqrt(sq_i / cfg.window)
                else:
                    res_v = res_i = math.inf  # (near) underflow: no bound, the exact verdict
            p_v, p_i = self._phasors.tolist()
            amp_v, amp_i = self._amplitudes.tolist()
            estimate = judge_window(cfg, end, p_v, p_i, amp_v, amp_i, res_v, res_i,
                                    margin=_RESIDUAL_MARGIN)
            if estimate is not None:
                return estimate
        return _estimate_windows(cfg, ops, window[0:1], window[1:2],
                                 np.array([end], dtype=np.int64))[0]

    def _estimate_with_steps(self, v_win: NDArray[np.float64], i_win: NDArray[np.float64],
                             ends: NDArray[np.int64]) -> list[ImpedanceEstimate | NoEstimate]:
        """Windows grouped by where block starts fall in them, each group with its steps."""
        groups: dict[tuple[int, ...], list[int]] = {}
        for k, end in enumerate(ends.tolist()):
            groups.setdefault(self._steps_in(end), []).append(k)
        results: list = [None] * len(ends)
        for steps, rows in groups.items():
            rows_a = np.asarray(rows)
            for k, r in zip(rows, _estimate_windows(
                    self.config, self._step_operators(steps), v_win[rows_a],
                    i_win[rows_a], ends[rows_a])):
                results[k] = r
        return results
