"""
Polynomial self-sensing model of the tubular actuator: displacement z = f(C).

Tube paper Eq. (6)-(10), Fig. 6: a cubic in x = (C - capacitance_ref) / capacitance_scale
(mid-point and half-width of the calibration range), coefficients ascending, m; none by default
(the paper prints none). Strain refers to ``length`` (0.110 m); the inverse is solved on the
calibrated range, where the model must be strictly monotonic.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import ArrayLike
from numpy.typing import NDArray

_DICT_KEYS = ('coefficients', 'capacitance_ref', 'capacitance_scale', 'length')


class SensingModelError(ValueError):
    """A sensing model was built, fitted or evaluated with a value it cannot take."""


def horner(coefficients: tuple[float, ...], x: float) -> float:
    """sum_k a_k x^k (tube Eq. 10) for one float, the same bits as numpy's ``Polynomial``."""
    x = 0.0 + 1.0 * x
    z = coefficients[-1] + x * 0
    for a in coefficients[-2::-1]:
        z = a + z * x
    return z


@dataclasses.dataclass(frozen=True)
class CubicSensingModel:
    """z = sum_k a_k x^k, x = (C - C_ref) / C_scale: displacement from C (tube Eq. 10)."""

    coefficients: tuple[float, ...]  # a_0 .. a_d, m, ascending powers of x (the paper: d = 3)
    capacitance_ref: float  # C_ref, F, > 0: mid-point of the calibrated range
    capacitance_scale: float  # C_scale, F, > 0: the calibrated range is C_ref +- C_scale
    length: float = 0.110  # tube length strain refers to, m (Sec. III-A)

    def __post_init__(self) -> None:
        coefficients = tuple(float(a) for a in self.coefficients)
        object.__setattr__(self, 'coefficients', coefficients)
        if not coefficients or not all(math.isfinite(a) for a in coefficients):
            msg = f'CubicSensingModel.coefficients must be non-empty and finite, got ' \
                  f'{coefficients}'
            raise SensingModelError(msg)
        for name in ('capacitance_ref', 'capacitance_scale', 'length'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'CubicSensingModel.{name} must be finite and > 0, got {value}'
                raise SensingModelError(msg)

    @classmethod
    def fit(
        cls,
        capacitance: ArrayLike,
        displacement: ArrayLike,
        degree: int = 3,
        *,
        length: float = 0.110,
    ) -> CubicSensingModel:
        """
        Least-squares fit of z = f(C) to self-sensed capacitances (F) and laser displacements
        (m) (Sec. III-C, Fig. 6); the calibrated range is the span of ``capacitance``.
        """
        c = np.asarray(capacitance, dtype=float).ravel()
        z = np.asarray(displacement, dtype=float).ravel()
        if c.shape != z.shape:
            msg = f'capacitance and displacement must have the same length, got {c.size}, ' \
                  f'{z.size}'
            raise SensingModelError(msg)
        if isinstance(degree, bool) or not isinstance(degree, int) or degree < 1:
            msg = f'degree must be an integer >= 1, got {degree!r}'
            raise SensingModelError(msg)
        if c.size <= degree:
            msg = f'a degree-{degree} fit needs more than {degree} points, got {c.size}'
            raise SensingModelError(msg)
        if not (np.isfinite(c).all() and np.isfinite(z).all()):
            msg = 'capacitance and displacement must be finite'
            raise SensingModelError(msg)
        if np.ptp(c) <= 0.0:
            msg = f'capacitance must vary to fit a model, got constant {c[0]} F'
            raise SensingModelError(msg)
        poly = Polynomial.fit(c, z, degree)  # maps [min C, max C] to x in [-1, 1]
        c_min, c_max = poly.domain
        return cls(coefficients=tuple(poly.coef), capacitance_ref=(c_min + c_max) / 2.0,
                   capacitance_scale=(c_max - c_min) / 2.0, length=length)

    @property
    def capacitance_range(self) -> tuple[float, float]:
        """The calibrated range of C, F."""
        return (self.capacitance_ref - self.capacitance_scale,
                self.capacitance_ref + self.capacitance_scale)

    @property
    def _poly(self) -> Polynomial:
        return Polynomial(self.coefficients)

    def _x(self, capacitance: ArrayLike) -> NDArray[np.float64]:
        return (np.asarray(capacitance, dtype=float) - self.capacitance_ref) \
            / self.capacitance_scale

    def displacement(self, capacitance: ArrayLike) -> NDArray[np.float64] | float:
        """Displacement for a capacitance C (F, extrapolated outside the calibration), m."""
        if isinstance(capacitance, float):  # one estimate (the node's, per block): floats
            return float(horner(self.coefficients,
                                (capacitance - self.capacitance_ref) / self.capacitance_scale))
        out = self._poly(self._x(capacitance))
        return float(out) if np.ndim(out) == 0 else out

    def strain(self, capacitance: ArrayLike) -> NDArray[np.float64] | float:
        """Strain z / length, 1."""
        return self.displacement(capacitance) / self.length

    def sensitivity(self, capacitance: ArrayLike) -> NDArray[np.float64] | float:
        """dz/dC, m/F."""
        out = self._poly.deriv()(self._x(capacitance)) / self.capacitance_scale
        return float(out) if np.ndim(out) == 0 else out

    def capacitance(
        self, displacement: ArrayLike, *, clip: bool = False
    ) -> NDArray[np.float64] | float:
        """
        The inverse: the capacitance (F) that gives ``displacement`` (m), on the calibrated
        range, where the model must be monotonic; outside it raises, or with ``clip`` clips.
        """
        z = np.asarray(displacement, dtype=float)
        grid = np.linspace(-1.0, 1.0, 2049)
        z_grid = self._poly(grid)
        steps = np.diff(z_grid)
        if not (np.all(steps > 0.0) or np.all(steps < 0.0)):
            msg = 'the sensing model is not monotonic on its calibrated range: no inverse'
            raise SensingModelError(msg)
        if steps[0] < 0.0:
            grid, z_grid = grid[::-1], z_grid[::-1]
        lo, hi = z_grid[0], z_grid[-1]
        if not np.isfinite(z).all():
            msg = 'displacement must be finite'
            raise SensingModelError(msg)
        outside = (z < lo) | (z > hi)
        if outside.any() and not clip:
            bad = z[outside].ravel()[0] if z.ndim else float(z)
            msg = (f'displacement {bad} m is outside the calibrated range [{lo}, {hi}] m '
                   '(use clip=True to clip)')
            raise SensingModelError(msg)
        z = np.clip(z, lo, hi)
        x = np.interp(z, z_grid, grid)
        deriv = self._poly.deriv()
        for _ in range(3):  # Newton polish of the interpolated start, monotonic branch
            x = np.clip(x - (self._poly(x) - z) / deriv(x), -1.0, 1.0)
        out = self.capacitance_ref + self.capacitance_scale * x
        return float(out) if np.ndim(out) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        """Flat parameters for a ROS parameter file: a float list and floats only."""
        return {'coefficients': [float(a) for a in self.coefficients],
                'capacitance_ref': float(self.capacitance_ref),
                'capacitance_scale': float(self.capacitance_scale),
                'length': float(self.length)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CubicSensingModel:
        """A model from :meth:`to_dict`'s output (:raises SensingModelError: other keys)."""
        keys = set(data)
        if keys != set(_DICT_KEYS):
            msg = (f'sensing model parameters need exactly {_DICT_KEYS}; missing '
                   f'{sorted(set(_DICT_KEYS) - keys)}, unknown {sorted(keys - set(_DICT_KEYS))}')
            raise SensingModelError(msg)
        return cls(coefficients=tuple(data['coefficients']),
                   capacitance_ref=float(data['capacitance_ref']),
                   capacitance_scale=float(data['capacitance_scale']),
                   length=float(data['length']))
