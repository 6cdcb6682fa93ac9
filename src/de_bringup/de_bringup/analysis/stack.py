"""
Metrics of the stack-transducer runs (001_ecc4d4a109eb0710.txt) from a bag (no rclpy here).

A bag is read in one pass into a :class:`StackRun` of SI time series; the metrics are plain numpy.
What each means where the paper leaves it open: docs/STACK.md, "What a stack metric means".
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from de_rosbag.reader import read_topics


@dataclasses.dataclass(frozen=True)
class StackRun:
    """
    The series of one stack run, SI units, ``t`` in s of sim time: ``truth`` (energy J, strain 1,
    force N, voltage_p V, charge C), ``estimate`` (energy, strain, load_force, charge), ``command``
    (power, peak_current, mode, voltage), ``setpoint`` (quantity, value; may be empty).
    """

    truth: dict[str, np.ndarray]
    estimate: dict[str, np.ndarray]
    command: dict[str, np.ndarray]
    setpoint: dict[str, np.ndarray]


STACK_TOPICS = {  # topic: fields of a stack run
    '/truth': ['energy', 'strain', 'force', 'voltage_p', 'charge'],
    '/strain': ['energy', 'strain', 'load_force', 'charge'],
    '/command': ['power', 'peak_current', 'mode', 'voltage'],
    '/setpoint': ['quantity', 'value'],
}


def read_run(path: Path | str) -> StackRun:
    """A stack run's bag in one pass (BagError: missing, or no ``truth`` / ``command``)."""
    read = read_topics(Path(path), STACK_TOPICS, optional=('/strain', '/setpoint'),
                       as_run=True)
    return StackRun(truth=read['/truth'], estimate=read['/strain'], command=read['/command'],
                    setpoint=read['/setpoint'])


def blocks_unanswered(run: StackRun) -> float:
    """Blocks the bench measured that no command answered (0 in a healthy lockstep run)."""
    return float(run.truth['t'].size - run.command['t'].size)


def _window(series: dict[str, np.ndarray], t0: float, t1: float) -> np.ndarray:
    t = series['t']
    return (t >= t0 - 1e-12) & (t <= t1 + 1e-12)


def setpoint_at(run: StackRun, t: np.ndarray) -> np.ndarray:
    """The setpoint in force at each time ``t`` s: the newest stamped not later (NaN before)."""
    sp = run.setpoint
    if sp['t'].size == 0:
        return np.full(np.shape(t), math.nan)
    order = np.argsort(sp['t'], kind='stable')
    ts, vs = sp['t'][order], sp['value'][order]
    k = np.searchsorted(ts, t, side='right') - 1
    return np.where(k >= 0, vs[np.clip(k, 0, None)], math.nan)


def energy_spread(run: StackRun, t0: float, t1: float) -> dict[str, float]:
    """Field energy std (true, estimate) and mean error to the setpoint in ``[t0, t1]``, mJ."""
    w = _window(run.truth, t0, t1)
    if not np.any(w):
        msg = f'no truth samples in [{t0:g}, {t1:g}] s'
        raise ValueError(msg)
    u = run.truth['energy'][w]
    we = _window(run.estimate, t0, t1)
    target = setpoint_at(run, run.truth['t'][w])
    return {
        'energy_std': float(np.std(u)) * 1e3,
        'energy_std_estimate': (float(np.std(run.estimate['energy'][we])) * 1e3
                                if np.any(we) else math.nan),
        'energy_mean_error': float(np.nanmean(u - target)) * 1e3,
    }


def switching_frequency(run: StackRun, t0: float, t1: float) -> float:
    """Changes of the commanded power state per second in ``[t0, t1]`` s, Hz."""
    w = _window(run.command, t0, t1)
    power = run.command['power'][w]
    if power.size < 2:
        return math.nan
    return float(np.count_nonzero(np.diff(power))) / (t1 - t0)


def switching_reduction(two_point: float, three_point: float) -> float:
    """``100 (1 - f_3PC / f_2PC)``, % (Section 5.3); NaN without a two-point frequency > 0."""
    if not (math.isfinite(two_point) and two_point > 0.0 and math.isfinite(three_point)):
        return math.nan
    return (1.0 - three_point / two_point) * 100.0


def estimate_error_stats(run: StackRun, field: str, t0: float, t1: float
                         ) -> dict[str, float]:
    """``mean``, ``std``, ``p2p`` of estimate minus truth of ``field`` in ``[t0, t1]`` s."""
    est, ok = _on_truth_times(run, field)
    w = _window(run.truth, t0, t1) & ok
    if not np.any(w):
        msg = f'no matched estimate and truth in [{t0:g}, {t1:g}] s'
        raise ValueError(msg)
    error = est[w] - run.truth[field][w]
    return {'mean': float(np.mean(error)), 'std': float(np.std(error)),
            'p2p': float(np.max(error) - np.min(error))}


def energy_per_sample(run: StackRun, t0: float, t1: float, threshold: float = 5.0e-6
                      ) -> float:
    """Mean |dU| (J) of truth intervals in ``[t0, t1]`` with |dU| > ``threshold`` (NaN: none)."""
    w = _window(run.truth, t0, t1)
    du = np.abs(np.diff(run.truth['energy'][w]))
    moved = du[du > threshold]
    return float(np.mean(moved)) if moved.size else math.nan


def settling_time(run: StackRun, t_step: float, band: float) -> float:
    """s from ``t_step`` until the true energy is within ``band`` J of the setpoint (NaN: never).
    """
    t = run.truth['t']
    after = t >= t_step
    target = setpoint_at(run, np.array([t_step]))[0]
    inside = after & (np.abs(run.truth['energy'] - target) <= band)
    if not np.any(inside):
        return math.nan
    return float(t[np.argmax(inside)] - t_step)


def moving_average(series: dict[str, np.ndarray], field: str, width: float
                   ) -> dict[str, np.ndarray]:
    """``series`` with ``field`` replaced by its centred moving average over ``width`` s."""
    t, x = series['t'], np.asarray(series[field], dtype=float)
    c = np.concatenate([[0.0], np.cumsum(x)])
    lo = np.searchsorted(t, t - 0.5 * width - 1e-12, side='left')
    hi = np.searchsorted(t, t + 0.5 * width + 1e-12, side='right')
    return {**series, field: (c[hi] - c[lo]) / np.maximum(hi - lo, 1)}


def first_within(series: dict[str, np.ndarray], field: str, t_step: float, target: float,
                 band: float) -> float:
    """s from ``t_step`` until ``series[field]`` is within ``band`` of ``target`` (NaN: never)."""
    t = series['t']
    inside = (t >= t_step - 1e-12) & (np.abs(series[field] - target) <= band)
    if not np.any(inside):
        return math.nan
    return float(t[np.argmax(inside)] - t_step)


def recovery_time(series: dict[str, np.ndarray], field: str, t_step: float, t_end: float,
                  target: float, band: float) -> float:
    """s after ``t_step`` from which ``series[field]`` stays in ``target +- band`` (NaN: never)."""
    w = _window(series, t_step, t_end)
    t, x = series['t'][w], series[field][w]
    if t.size == 0:
        return math.nan
    outside = np.abs(x - target) > band
    if outside[-1]:
        return math.nan
    if not np.any(outside):
        return 0.0
    last = np.nonzero(outside)[0][-1]
    return float(t[last + 1] - t_step)


def rise_time(series: dict[str, np.ndarray], field: str, t_step: float, start: float,
              final: float, fraction: float = 0.9) -> float:
    """s from ``t_step`` until ``series[field]`` covers ``fraction`` of the step (NaN: never)."""
    t = series['t']
    level = start + fraction * (final - start)
    sign = 1.0 if final > start else -1.0
    reached = (t >= t_step - 1e-12) & (sign * (series[field] - level) >= 0.0)
    if not np.any(reached):
        return math.nan
    return float(t[np.argmax(reached)] - t_step)


def window_stats(series: dict[str, np.ndarray], field: str, t0: float, t1: float
                 ) -> dict[str, float]:
    """``mean``, ``std``, ``p2p`` of ``series[field]`` in ``[t0, t1]`` (ValueError: no sample)."""
    w = _window(series, t0, t1)
    if not np.any(w):
        msg = f'no {field} samples in [{t0:g}, {t1:g}] s'
        raise ValueError(msg)
    x = series[field][w]
    return {'mean': float(np.mean(x)), 'std': float(np.std(x)),
            'p2p': float(np.max(x) - np.min(x))}


def converter_switching_frequency(run: StackRun, t0: float, t1: float,
                                  threshold: float = 2.0e-9) -> float:
    """Changes of the converter's activity per second in ``[t0, t1]``, Hz."""
    w = _window(run.truth, t0, t1)
    dq = np.diff(run.truth['charge'][w])
    if dq.size < 2:
        return math.nan
    state = np.where(dq > threshold, 1, np.where(dq < -threshold, -1, 0))
    return float(np.count_nonzero(np.diff(state))) / (t1 - t0)


def _on_truth_times(run: StackRun, field: str) -> tuple[np.ndarray, np.ndarray]:
    """The estimate's ``field`` at the truth's times (both are stamped at a block's end)."""
    est_t = run.estimate['t']
    k = np.clip(np.searchsorted(est_t, run.truth['t'] - 1e-9), 0, max(est_t.size - 1, 0))
    matched = np.abs(est_t[k] - run.truth['t']) < 1e-7 if est_t.size else np.zeros(0, bool)
    return run.estimate[field][k], matched


def estimation_errors(run: StackRun, t0: float, t1: float) -> dict[str, float]:
    """
    Strain and load errors of the estimate against laser and load cell in ``[t0, t1]``: ``strain``
    and ``strain_estimate`` (means, %), ``strain_error`` (mean |error| / mean strain, %), ``force``
    and ``force_estimate`` (N), ``force_error`` (mean |error| / mean |force|, %; NaN below 0.1 N).
    """
    w = _window(run.truth, t0, t1)
    eps_hat, ok = _on_truth_times(run, 'strain')
    f_hat, _ = _on_truth_times(run, 'load_force')
    w = w & ok
    if not np.any(w):
        msg = f'no matched estimate and truth in [{t0:g}, {t1:g}] s'
        raise ValueError(msg)
    eps = run.truth['strain'][w]
    force = run.truth['force'][w]
    mean_f = float(np.mean(np.abs(force)))
    return {
        'strain': float(np.mean(eps)) * 100.0,
        'strain_estimate': float(np.mean(eps_hat[w])) * 100.0,
        'strain_error': float(np.mean(np.abs(eps_hat[w] - eps)) / abs(np.mean(eps))) * 100.0,
        'force': float(np.mean(force)),
        'force_estimate': float(np.mean(f_hat[w])),
        'force_error': (float(np.mean(np.abs(f_hat[w] - force))) / mean_f * 100.0
                        if mean_f >= 0.1 else math.nan),
    }


def amplitude_ratio(run: StackRun, t0: float, t1: float, frequency: float,
                    amplitude: float) -> float:
    """Gain of the true energy at ``frequency`` Hz over ``amplitude`` J, dB (Fig. 9)."""
    w = _window(run.truth, t0, t1)
    t, u = run.truth['t'][w], run.truth['energy'][w]
    basis = np.column_stack([np.cos(2 * np.pi * frequency * t),
                             np.sin(2 * np.pi * frequency * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, u, rcond=None)
    return 20.0 * math.log10(math.hypot(coef[0], coef[1]) / amplitude)


def log_sweep_cycles(t: np.ndarray, f0: float, f1: float, duration: float) -> np.ndarray:
    """Cycles of the sweep ``f0 (f1 / f0)^(t / duration)``, as the waveform node's."""
    k = math.log(f1 / f0)
    tau = np.clip(t, 0.0, duration)
    return f0 * duration / k * (np.exp(k * tau / duration) - 1.0)


def sweep_response(run: StackRun, *, start: float, f0: float, f1: float, duration: float,
                   amplitude: float, settle: float = 0.0, bins: int = 24, width: float = 0.08
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude part of :func:`sweep_bode`: (centre frequencies in Hz, gains in dB)."""
    freqs, gains, _ = sweep_bode(run, start=start, f0=f0, f1=f1, duration=duration,
                                 amplitude=amplitude, settle=settle, bins=bins, width=width)
    return freqs, gains


def sweep_bode(run: StackRun, *, start: float, f0: float, f1: float, duration: float,
               amplitude: float, settle: float = 0.0, bins: int = 24, width: float = 0.08
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Frequency response of the true energy to a logarithmic setpoint sweep (Fig. 9): per log-spaced
    centre, ``a sin(phi) + b cos(phi) + c`` fitted over the time the sweep is within ``1 +- width``
    of it; gain ``hypot(a, b) / amplitude``, phase ``atan2(b, a)`` (unwrapped); ``settle`` s after
    ``start`` left out. :returns: (centres Hz, gains dB, phases deg; NaN bins).
    """
    t = run.truth['t'] - start
    u = run.truth['energy']
    phase = 2.0 * np.pi * log_sweep_cycles(t, f0, f1, duration)
    inst = f0 * (f1 / f0) ** (np.clip(t, 0.0, duration) / duration)
    inside = (t >= settle) & (t <= duration)
    centres = np.geomspace(f0 * (1 + width), f1 / (1 + width), bins)
    gains = np.full(bins, math.nan)
    phases = np.full(bins, math.nan)
    for j, fc in enumerate(centres):
        w = inside & (inst >= fc / (1 + width)) & (inst <= fc * (1 + width))
        if np.count_nonzero(w) < 8:
            continue
        basis = np.column_stack([np.sin(phase[w]), np.cos(phase[w]), np.ones(np.count_nonzero(w))])
        coef, *_ = np.linalg.lstsq(basis, u[w], rcond=None)
        gains[j] = 20.0 * math.log10(math.hypot(coef[0], coef[1]) / amplitude)
        phases[j] = math.atan2(coef[1], coef[0])
    ok = np.isfinite(phases)
    phases[ok] = np.degrees(np.unwrap(phases[ok]))
    return centres, gains, phases


def cutoff_frequency(freqs: np.ndarray, gains: np.ndarray, level: float = -3.0) -> float:
    """First frequency, Hz, with the gain below ``level`` dB (log-interpolated; NaN: never)."""
    ok = np.isfinite(gains)
    f, g = freqs[ok], gains[ok]
    below = np.nonzero(g < level)[0]
    if below.size == 0:
        return math.nan
    k = below[0]
    if k == 0:
        return float(f[0])
    x = (level - g[k - 1]) / (g[k] - g[k - 1])
    return float(math.exp(math.log(f[k - 1]) + x * (math.log(f[k]) - math.log(f[k - 1]))))
