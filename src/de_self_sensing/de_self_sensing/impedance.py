"""
Impedance at the probe frequency: what the windowed and the sliding estimators share.

Tube paper Sec. III-B: a series RC at the probe (Fig. 1 b, leakage neglected), ``Z = V / I = R + 1
/ (j omega C)`` (tube Eq. 2-3), ``R = Re Z``, ``C = -1 / (omega Im Z)`` (tube Eq. 4):
:func:`impedance`; the verdict on a window (:func:`judge`, never NaN), the probe settings
(:func:`check_probe_settings`), a paired block (:func:`paired_block`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

DetrendOrder = Literal['none', 'constant', 'linear', 'quadratic']
# Largest stream index the estimators take: their window ends and the sliding DFT's
# 'no bad sample yet' marker (-2^62) are int64, so indices stay well inside it. A node feeds
# them the index counted from its stream's start (a uint64 first_index may be near 2^64).
MAX_STREAM_INDEX = 2**61
TREND_ORDER = {  # polynomial order of each detrend choice (-1: no trend)
    'none': -1, 'constant': 0, 'linear': 1, 'quadratic': 2}


class EstimatorConfigError(ValueError):
    """An estimator was configured with a value it cannot take."""


class EstimatorInputError(ValueError):
    """An estimator was fed samples it cannot use (shapes, indices)."""


@dataclasses.dataclass(frozen=True)
class ImpedanceEstimate:
    """One impedance estimate at the probing frequency (tube Eq. 3-4)."""

    last_index: int  # stream index of the last sample used
    capacitance: float  # C, F (> 0)
    resistance: float  # series R = Re Z, ohm (noise may make a small one negative)
    voltage_amplitude: float  # probe |V|, V (peak)
    current_amplitude: float  # probe |I|, A (peak)


@dataclasses.dataclass(frozen=True)
class NoEstimate:
    """A window (or sample) that gave no estimate, and why (for the node's log)."""

    last_index: int  # stream index of the window's last sample
    reason: str


def check_integer(name: str, field: str, value: object) -> None:
    """Raise unless ``value`` is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        msg = f'{name}.{field} must be an integer >= 1, got {value!r}'
        raise EstimatorConfigError(msg)


def check_probe_settings(name: str, cfg: object) -> None:
    """Validate the probe settings both estimators share (``name``: the config's, for messages)."""
    if not (math.isfinite(cfg.sample_rate) and cfg.sample_rate > 0.0):
        msg = f'{name}.sample_rate must be finite and > 0 Hz, got {cfg.sample_rate}'
        raise EstimatorConfigError(msg)
    check_integer(name, 'window', cfg.window)
    nyquist = cfg.sample_rate / 2.0
    if not (math.isfinite(cfg.probe_frequency) and 0.0 < cfg.probe_frequency < nyquist):
        msg = (f'{name}.probe_frequency must be in (0, {nyquist}) Hz (below Nyquist), '
               f'got {cfg.probe_frequency}')
        raise EstimatorConfigError(msg)
    if cfg.window * cfg.probe_frequency / cfg.sample_rate < 1.0:
        msg = (f'{name}.window must hold at least one probe period '
               f'({math.ceil(cfg.sample_rate / cfg.probe_frequency)} samples), '
               f'got {cfg.window}')
        raise EstimatorConfigError(msg)
    if cfg.detrend not in TREND_ORDER:
        msg = f'{name}.detrend must be one of {tuple(TREND_ORDER)}, got {cfg.detrend!r}'
        raise EstimatorConfigError(msg)
    if cfg.window < 2 + TREND_ORDER[cfg.detrend] + 2:
        msg = f'{name}.window {cfg.window} is too short for detrend {cfg.detrend!r}'
        raise EstimatorConfigError(msg)
    for field in ('min_probe_voltage', 'min_probe_current'):
        value = getattr(cfg, field)
        if not (math.isfinite(value) and value >= 0.0):
            msg = f'{name}.{field} must be finite and >= 0, got {value}'
            raise EstimatorConfigError(msg)
    if math.isnan(cfg.max_residual_ratio) or cfg.max_residual_ratio <= 0.0:
        msg = (f'{name}.max_residual_ratio must be > 0 (inf disables), got '
               f'{cfg.max_residual_ratio}')
        raise EstimatorConfigError(msg)


def impedance(p_v: NDArray[np.complex128], p_i: NDArray[np.complex128],
              omega: float) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
    """
    (Z, ohm; C, F) of the series RC from the phasors ``p_v`` (V), ``p_i`` (A) at ``omega``
    (rad/s): ``Z = V / I`` (tube Eq. 3), ``C = -1 / (omega Im Z)`` (tube Eq. 4); R = Re Z.
    """
    with np.errstate(divide='ignore', invalid='ignore'):
        z = p_v / p_i  # tube Eq. (3)
        cap = -1.0 / (omega * z.imag)  # tube Eq. (4)
    return z, cap


def judge(
    config: Any,
    last_index: NDArray[np.int64],
    p_v: NDArray[np.complex128],
    p_i: NDArray[np.complex128],
    res_v: NDArray[np.float64],
    res_i: NDArray[np.float64],
    finite: NDArray[np.bool_],
) -> list[ImpedanceEstimate | NoEstimate]:
    """
    Each window's estimate from its phasors (V, A), or the reason there is none: non-finite
    samples, a probe amplitude below its minimum, a residual RMS (V, A; 0: unchecked) above
    ``max_residual_ratio``, an impedance that is not capacitive.
    """
    out: list[ImpedanceEstimate | NoEstimate] = []
    amp_v = np.abs(p_v)
    amp_i = np.abs(p_i)
    z, cap = impedance(p_v, p_i, config.omega)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio_v = res_v / (amp_v / math.sqrt(2.0))
        ratio_i = res_i / (amp_i / math.sqrt(2.0))
    limit = config.max_residual_ratio
    for k in range(len(last_index)):
        idx = int(last_index[k])
        if not finite[k]:
            out.append(NoEstimate(idx, 'non-finite voltage or current samples in window'))
        elif amp_v[k] < config.min_probe_voltage:
            out.append(NoEstimate(
                idx, f'probe voltage amplitude {amp_v[k]:.3g} V below min_probe_voltage '
                f'{config.min_probe_voltage:.3g} V (probe off or missing)'))
        elif amp_i[k] < config.min_probe_current:
            out.append(NoEstimate(
                idx, f'probe current amplitude {amp_i[k]:.3g} A below min_probe_current '
                f'{config.min_probe_current:.3g} A (open circuit?)'))
        elif ratio_v[k] > limit or ratio_i[k] > limit:
            out.append(NoEstimate(
                idx, f'residual after probe+trend fit {ratio_v[k]:.3g} (V), {ratio_i[k]:.3g}'
                f' (I) of the probe amplitude exceeds max_residual_ratio {limit:.3g} '
                '(actuation transient in window)'))
        elif not (z[k].imag < 0.0 and math.isfinite(cap[k])):
            out.append(NoEstimate(idx, f'impedance {z[k]:.4g} ohm is not capacitive'))
        else:
            out.append(ImpedanceEstimate(
                last_index=idx, capacitance=float(cap[k]), resistance=float(z[k].real),
                voltage_amplitude=float(amp_v[k]), current_amplitude=float(amp_i[k])))
    return out


def judge_window(config: Any, last_index: int, p_v: complex, p_i: complex, amp_v: float,
                 amp_i: float, res_v: float, res_i: float,
                 margin: float = 0.0) -> ImpedanceEstimate | None:
    """
    :func:`judge` of one finite window bit for bit in floats; None where judge gives a
    :class:`NoEstimate` or a residual ratio is within ``margin`` of the limit.
    """
    if not (amp_v >= config.min_probe_voltage and amp_i >= config.min_probe_current):
        return None
    rms_v, rms_i = amp_v / math.sqrt(2.0), amp_i / math.sqrt(2.0)
    if not (rms_v > 0.0 and rms_i > 0.0):  # a zero amplitude (judge's ratio is inf or nan)
        return None
    limit = config.max_residual_ratio * (1.0 - margin)
    if res_v / rms_v > limit or res_i / rms_i > limit:
        return None
    v_r, v_i, i_r, i_i = p_v.real, p_v.imag, p_i.real, p_i.imag
    if abs(i_r) >= abs(i_i):
        rat = i_i / i_r
        scl = 1.0 / (i_r + i_i * rat)
        z_r, z_i = (v_r + v_i * rat) * scl, (v_i - v_r * rat) * scl  # tube Eq. (3)
    else:
        rat = i_r / i_i
        scl = 1.0 / (i_i + i_r * rat)
        z_r, z_i = (v_r * rat + v_i) * scl, (v_i * rat - v_r) * scl  # tube Eq. (3)
    x = config.omega * z_i
    if not x < 0.0:  # not capacitive (or -0.0, where C would be infinite)
        return None
    cap = -1.0 / x  # tube Eq. (4)
    if not math.isfinite(cap):
        return None
    return ImpedanceEstimate(last_index=last_index, capacitance=cap, resistance=z_r,
                             voltage_amplitude=amp_v, current_amplitude=amp_i)


def paired_block(voltage: ArrayLike, current: ArrayLike,
                 first_index: int) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """One block of paired samples as arrays; :raises EstimatorInputError: a bad block or index."""
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    if v.ndim != 1 or i.ndim != 1:
        v, i = v.ravel(), i.ravel()
    if v.shape != i.shape or v.size == 0:
        msg = f'voltage and current blocks must be non-empty and equal, got {v.shape}, {i.shape}'
        raise EstimatorInputError(msg)
    first_index = int(first_index)
    if first_index < 0:
        msg = f'first_index must be >= 0, got {first_index}'
        raise EstimatorInputError(msg)
    if first_index + v.size > MAX_STREAM_INDEX:
        msg = (f'block {first_index} .. {first_index + v.size - 1} reaches beyond stream index '
               f'2^61 (the window arithmetic is int64): count the stream from its start')
        raise EstimatorInputError(msg)
    return v, i, first_index


