"""
Rate-aware sensing model of the tubular actuator: the cubic z = f(C) plus low-passed terms.

Tube Eq. (10) extended (beyond the paper; why: docs/TUBE.md)::

    x     = (C - C_ref) / C_scale                              (as in tube Eq. (10))
    x_j  <- x_j + (1 - exp(-dt / tau_j)) (x - x_j)             (one update per estimate)
    z     = sum_k a_k x^k + sum_j g_j (x_j - x)                 (m)

In steady state the cubic; each x_j starts at the first estimate's x.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_self_sensing.sensing_model import CubicSensingModel
from de_self_sensing.sensing_model import SensingModelError

#: Time constants tried by :func:`fit_dynamic_model` before the polish, s.
DEFAULT_TIME_CONSTANT_GRID = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
#: Accepted range of a time constant, s: longer than one 32 Hz estimate, shorter than 1 h.
TIME_CONSTANT_RANGE = (0.05, 3600.0)
#: Smallest ratio of neighbouring time constants. Two nearly equal low-passes with large
#: opposite gains make a derivative of x, which fits noise and is not a creep mode.
MIN_TIME_CONSTANT_RATIO = 2.0


@dataclasses.dataclass(frozen=True)
class DynamicSensingModel:
    """z = cubic(x) + sum_j g_j (x_j - x), x_j first-order low-passes of x (module docstring)."""

    static: CubicSensingModel  # the cubic of tube Eq. (10) (steady state) and its normalisation
    time_constants: tuple[float, ...]  # tau_j, s, ascending, in TIME_CONSTANT_RANGE
    gains: tuple[float, ...]  # g_j, m per unit of normalised capacitance

    def __post_init__(self) -> None:
        taus = tuple(float(t) for t in self.time_constants)
        gains = tuple(float(g) for g in self.gains)
        object.__setattr__(self, 'time_constants', taus)
        object.__setattr__(self, 'gains', gains)
        if len(taus) != len(gains):
            msg = (f'DynamicSensingModel needs one gain per time constant, got {len(taus)} '
                   f'time constants and {len(gains)} gains')
            raise SensingModelError(msg)
        lo, hi = TIME_CONSTANT_RANGE
        for tau in taus:
            if not (math.isfinite(tau) and lo <= tau <= hi):
                msg = f'DynamicSensingModel time constant {tau} s is outside [{lo}, {hi}] s'
                raise SensingModelError(msg)
        if any(b < MIN_TIME_CONSTANT_RATIO * a * (1.0 - 1e-9) for a, b in zip(taus, taus[1:])):
            msg = (f'DynamicSensingModel time constants must be ascending, each at least '
                   f'{MIN_TIME_CONSTANT_RATIO:g} x the one before, got {taus}')
            raise SensingModelError(msg)
        if not all(math.isfinite(g) for g in gains):
            msg = f'DynamicSensingModel gains must be finite, got {gains}'
            raise SensingModelError(msg)

    @property
    def length(self) -> float:
        """Tube length strain refers to, m."""
        return self.static.length

    @property
    def capacitance_range(self) -> tuple[float, float]:
        """The calibrated range of C, F."""
        return self.static.capacitance_range

    def normalised(self, capacitance: ArrayLike) -> NDArray[np.float64]:
        """x = (C - C_ref) / C_scale."""
        s = self.static
        return (np.asarray(capacitance, dtype=float) - s.capacitance_ref) / s.capacitance_scale

    def displacement_series(self, time: ArrayLike, capacitance: ArrayLike) -> NDArray[np.float64]:
        """z (m) of a sequence of valid estimates (times s, increasing; C in F), as the tracker."""
        x = self.normalised(capacitance)
        lows = lowpass_series(np.asarray(time, dtype=float), x, self.time_constants)
        z = np.asarray(self.static.displacement(capacitance), dtype=float)
        for g, xj in zip(self.gains, lows):
            z = z + g * (xj - x)
        return z

    def tracker(self) -> SensingModelTracker:
        """A streaming evaluator, one :meth:`SensingModelTracker.update` per estimate."""
        return SensingModelTracker(self)

    def to_dict(self) -> dict[str, Any]:
        """Flat parameters for a ROS parameter file (the cubic's plus two float lists)."""
        return {**self.static.to_dict(), 'lowpass_times': list(self.time_constants),
                'lowpass_gains': list(self.gains)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DynamicSensingModel:
        """Rebuild from :meth:`to_dict` output; raises SensingModelError on bad keys."""
        rest = {k: v for k, v in data.items() if k not in ('lowpass_times', 'lowpass_gains')}
        missing = {'lowpass_times', 'lowpass_gains'} - set(data)
        if missing:
            msg = f'dynamic sensing model parameters miss {sorted(missing)}'
            raise SensingModelError(msg)
        return cls(static=CubicSensingModel.from_dict(rest),
                   time_constants=tuple(data['lowpass_times']),
                   gains=tuple(data['lowpass_gains']))


class SensingModelTracker:
    """The model's state over a stream of estimates, the low-passes of x (none for a cubic)."""

    def __init__(self, model: DynamicSensingModel | CubicSensingModel) -> None:
        if isinstance(model, CubicSensingModel):
            model = DynamicSensingModel(static=model, time_constants=(), gains=())
        self.model = model
        self._lows: list[float] | None = None
        self._time: float | None = None
        self.displacement = math.nan

    def update(self, time: float, capacitance: float) -> float:
        """z (m) at one valid estimate of C (F) at ``time`` (s); kept in ``displacement``."""
        if not (math.isfinite(time) and math.isfinite(capacitance)):
            msg = f'sensing model input must be finite, got t {time} s, C {capacitance} F'
            raise SensingModelError(msg)
        m = self.model
        s = m.static
        capacitance = float(capacitance)
        x = (capacitance - s.capacitance_ref) / s.capacitance_scale  # normalised(), in floats
        if self._lows is None:
            self._lows = [x] * len(m.time_constants)
        elif time > self._time:
            dt = time - self._time
            self._lows = [xj + (1.0 - math.exp(-dt / tau)) * (x - xj)
                          for xj, tau in zip(self._lows, m.time_constants)]
        if self._time is None or time > self._time:
            self._time = time
        z = s.displacement(capacitance)
        for g, xj in zip(m.gains, self._lows):
            z += g * (xj - x)
        self.displacement = z
        return z


def lowpass_series(time: NDArray[np.float64], x: NDArray[np.float64],
                   time_constants: tuple[float, ...]) -> list[NDArray[np.float64]]:
    """The low-passes of ``x`` at ``time`` from x[0], as :class:`SensingModelTracker` runs them."""
    if time.shape != x.shape:
        msg = f'time and x must have the same shape, got {time.shape} and {x.shape}'
        raise SensingModelError(msg)
    out = []
    dt = np.diff(time)
    if (dt <= 0.0).any():
        msg = 'estimate times must be strictly increasing'
        raise SensingModelError(msg)
    for tau in time_constants:
        alpha = (1.0 - np.exp(-dt / tau)).tolist()
        xs = x.tolist()
        y = [0.0] * len(xs)
        if xs:
            acc = xs[0]
            y[0] = acc
            for k in range(1, len(xs)):
                acc += alpha[k - 1] * (xs[k] - acc)
                y[k] = acc
        out.append(np.asarray(y))
    return out


@dataclasses.dataclass(frozen=True)
class DynamicFit:
    """A fitted rate-aware model and how the time constants were chosen."""

    model: DynamicSensingModel
    residual_rms: float  # RMS fit residual on the fitted estimates, m
    scan: tuple[tuple[tuple[float, ...], float], ...]  # (taus, residual m) tried, best first


def _solve(x: NDArray[np.float64], lows: list[NDArray[np.float64]], z: NDArray[np.float64],
           fit_mask: NDArray[np.bool_], degree: int) -> tuple[NDArray[np.float64], float]:
    columns = [x ** k for k in range(degree + 1)] + [xj - x for xj in lows]
    a = np.column_stack(columns)[fit_mask]
    coef, *_ = np.linalg.lstsq(a, z[fit_mask], rcond=None)
    r = a @ coef - z[fit_mask]
    return coef, float(np.sqrt(np.mean(r * r)))


def fit_dynamic_model(
    time: ArrayLike,
    capacitance: ArrayLike,
    displacement: ArrayLike,
    *,
    fit_mask: ArrayLike | None = None,
    n_time_constants: int = 2,
    degree: int = 3,
    length: float = 0.110,
    grid: tuple[float, ...] = DEFAULT_TIME_CONSTANT_GRID,
    polish: bool = True,
) -> DynamicFit:
    """
    Fit the rate-aware model to a calibration run: valid estimates' times (s, increasing),
    capacitances (F) and laser displacements (m; NaN: none, left out of the fit, as those
    outside ``fit_mask``); the time constants from the fit residual over every ascending
    combination of ``grid`` (s), then a Nelder-Mead polish in log tau.
    """
    t = np.asarray(time, dtype=float).ravel()
    c = np.asarray(capacitance, dtype=float).ravel()
    z = np.asarray(displacement, dtype=float).ravel()
    if not (t.shape == c.shape == z.shape):
        msg = f'time, capacitance and displacement differ in length: {t.size}, {c.size}, {z.size}'
        raise SensingModelError(msg)
    if not (np.isfinite(t).all() and np.isfinite(c).all()):
        msg = 'time and capacitance must be finite (pass only valid estimates)'
        raise SensingModelError(msg)
    if isinstance(n_time_constants, bool) or not isinstance(n_time_constants, int) \
            or n_time_constants < 1:
        msg = f'n_time_constants must be an integer >= 1, got {n_time_constants!r}'
        raise SensingModelError(msg)
    mask = np.isfinite(z) if fit_mask is None else (np.asarray(fit_mask, bool) & np.isfinite(z))
    if mask.sum() <= 4 * (degree + 1 + n_time_constants):
        msg = f'a rate-aware fit needs more points, got {int(mask.sum())}'
        raise SensingModelError(msg)
    lo, hi = TIME_CONSTANT_RANGE
    if len(grid) < n_time_constants or not all(lo <= g <= hi for g in grid):
        msg = f'grid needs >= {n_time_constants} time constants in [{lo}, {hi}] s, got {grid}'
        raise SensingModelError(msg)
    static = CubicSensingModel.fit(c[mask], z[mask], degree, length=length)
    x = (c - static.capacitance_ref) / static.capacitance_scale

    def residual(taus: tuple[float, ...]) -> float:
        return _solve(x, lowpass_series(t, x, taus), z, mask, degree)[1]

    def separated(taus: tuple[float, ...]) -> bool:
        return all(b >= MIN_TIME_CONSTANT_RATIO * a for a, b in zip(taus, taus[1:]))

    combos = [taus for taus in itertools.combinations(sorted(grid), n_time_constants)
              if separated(taus)]
    if not combos:
        msg = (f'grid {grid} has no {n_time_constants} time constants '
               f'{MIN_TIME_CONSTANT_RATIO:g} x apart')
        raise SensingModelError(msg)
    scan = sorted(((taus, residual(taus)) for taus in combos), key=lambda item: item[1])
    best = scan[0][0]
    if polish:
        def objective(log_taus: NDArray[np.float64]) -> float:
            taus = tuple(sorted(float(v) for v in np.exp(log_taus)))
            if not all(lo <= v <= hi for v in taus) or not separated(taus):
                return math.inf
            return residual(taus)

        from scipy.optimize import minimize  # here: the estimator node starts without it

        res = minimize(objective, np.log(best), method='Nelder-Mead',
                       options={'xatol': 0.02, 'fatol': 1e-12, 'maxiter': 200})
        if math.isfinite(res.fun) and res.fun < scan[0][1]:
            best = tuple(sorted(float(v) for v in np.exp(res.x)))
    coef, rms = _solve(x, lowpass_series(t, x, best), z, mask, degree)
    model = DynamicSensingModel(
        static=CubicSensingModel(coefficients=tuple(coef[:degree + 1]),
                                 capacitance_ref=static.capacitance_ref,
                                 capacitance_scale=static.capacitance_scale, length=length),
        time_constants=best, gains=tuple(coef[degree + 1:]))
    return DynamicFit(model=model, residual_rms=rms, scan=tuple(scan))
