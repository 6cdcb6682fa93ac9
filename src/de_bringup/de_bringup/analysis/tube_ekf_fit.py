"""
The stack EKF's model fitted to the tube (cross pairing ``cross_tube_ekf_open_0.05``; no rclpy).

:class:`StackParameters` fitted to a tube calibration run: eps = z / L (L = z_0 = 110 mm),
``C_p(eps) = C_p,0 / (1 - eps)^kappa`` (stack Eq. 7) to the true capacitance, Y, eta_E, E_1, eta_1
(stack Eq. 3, 6, 13) to the laser with V the tube's wall volume, ``m_B`` at :data:`INERTIAL_POLE`
f_s, sigma_load = 0, ``tau_p = C_p,0 R_l`` (stack Eq. 9). Why: docs/TUBE.md.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray
import yaml

from de_models.stack import elastic_tension
from de_models.stack import StackParameters

TUBE_LENGTH = 0.110  # m, free length: eps = z / L and z_0 = L
TUBE_SERIES_RESISTANCE = 200.0e3  # ohm, 2 R_e of the tube's electrodes (Eq. 1 of the tube paper)
# Electroded wall volume 2 pi R H h (Table I: R 7.5 mm, H 0.254 mm, h 80 mm), m^3.
TUBE_VOLUME = 2.0 * math.pi * 7.5e-3 * 0.254e-3 * 80.0e-3
INERTIAL_POLE = 0.5  # the inertial pole gamma_1 eta_E, in units of f_s (rad/s per Hz)
FIT_FIELDS = ('youngs_modulus', 'eta_e', 'e1', 'eta1')
START = (4.0e5, 5.0e4, 1.0e5, 1.0e6)  # Pa, Pa s, Pa, Pa s: where the least squares starts


class TubeFitError(ValueError):
    """The data cannot support the fit (too short, no voltage, non-finite)."""


@dataclasses.dataclass(frozen=True)
class TubeEkfFit:
    """
    The fitted model: ``params``, ``capacitance_error`` (RMS relative of C(eps)),
    ``model_error_percent`` (RMS(laser - model) / ptp(laser)), ``leakage_conductance`` (S),
    ``n_samples``.
    """

    params: StackParameters
    capacitance_error: float
    model_error_percent: float
    leakage_conductance: float
    n_samples: int

    def parameters(self) -> dict[str, float | int]:
        """The ``ekf_estimator`` node's material parameters (the StackParameters fields)."""
        return {f.name: getattr(self.params, f.name) for f in dataclasses.fields(self.params)}


def fit_capacitance_law(displacement: ArrayLike, capacitance: ArrayLike,
                        length: float = TUBE_LENGTH) -> tuple[float, float, float]:
    """
    C_p,0 (F), kappa and the RMS relative residual of stack Eq. 7 from elongation ``z`` (m) and
    capacitance (F) pairs, eps = z / ``length``. :raises TubeFitError: < 3 pairs, no spread.
    """
    z = np.asarray(displacement, dtype=float)
    c = np.asarray(capacitance, dtype=float)
    ok = np.isfinite(z) & np.isfinite(c) & (c > 0.0)
    if ok.sum() < 3 or np.ptp(z[ok]) <= 0.0:
        raise TubeFitError('the capacitance fit needs 3 or more finite pairs with spread in z')
    eps = z[ok] / length
    a = np.column_stack([np.ones(eps.size), -np.log1p(-eps)])
    coef, *_ = np.linalg.lstsq(a, np.log(c[ok]), rcond=None)
    res = np.log(c[ok]) - a @ coef
    return float(math.exp(coef[0])), float(coef[1]), float(np.sqrt(np.mean(res * res)))


def inertial_mass(params: StackParameters, sample_rate: float) -> float:
    """m_B, kg, putting the inertial pole gamma_1 eta_E at INERTIAL_POLE f_s (stack Eq. 13)."""
    pole = INERTIAL_POLE * sample_rate
    eta = max(params.eta_e, 1.0)
    return params.volume * eta / (pole * params.z0 * params.z0)  # gamma_1 = V / (m z_0^2)


def simulate_strain(voltage_p: ArrayLike, sample_rate: float,
                    params: StackParameters) -> NDArray[np.float64]:
    """
    Strain of the EKF's model (stack Eq. 13, sigma_load = 0, q = C_p(eps) v_p) driven by v_p,
    V per sample, explicit Euler at f_s (the EKF's prediction, stack Eq. 17); eps before each
    sample's voltage acts, 1; inf from where it diverges.
    """
    v = np.asarray(voltage_p, dtype=float).tolist()
    t = 1.0 / sample_rate
    g = params.gamma1
    eta_e, e1, r = params.eta_e, params.e1, params.e1 / params.eta1
    kap = params.kappa
    c_over_v = params.c_p0 / params.volume
    out = np.empty(len(v))
    e = ed = ee = 0.0
    for k, vk in enumerate(v):
        out[k] = e
        s = 1.0 - e
        if not (0.0 < s < 2.0):
            out[k:] = math.inf
            break
        # beta sigma_el = q^2 (1 - eps)^kappa / (V C_p,0) = C_p(eps) v^2 / V, stack Eq. (4), (7),
        # (11)
        el = c_over_v * vk * vk * s ** -kap
        sact = el - float(elastic_tension(e, params)) - eta_e * ed - e1 * ee  # stack Eq. (2), (3)
        e, ed, ee = e + t * ed, ed + t * g * sact / s, ee + t * ed - t * r * ee
    return out


def _with(params: StackParameters, values: ArrayLike, sample_rate: float) -> StackParameters:
    p = dataclasses.replace(params, **dict(zip(FIT_FIELDS, (float(x) for x in values))))
    return dataclasses.replace(p, mass=inertial_mass(p, sample_rate))


def fit_mechanics(voltage_p: ArrayLike, displacement: ArrayLike, sample_rate: float,
                  base: StackParameters, *, skip: float = 0.0,
                  start: ArrayLike = START, decimate: int = 1) -> tuple[StackParameters, float]:
    """
    Y, eta_E, E_1, eta_1 (and m_B) that make the model driven by v_p (V) follow the elongation (m)
    after ``skip`` s, on every ``decimate``-th sample: (parameters, RMS(z - model) / ptp(z) %).
    :raises TubeFitError: lengths differ or too few usable samples.
    """
    v = np.asarray(voltage_p, dtype=float)
    z = np.asarray(displacement, dtype=float)
    if v.shape != z.shape or v.ndim != 1:
        raise TubeFitError(f'voltage and displacement differ in shape: {v.shape}, {z.shape}')
    t = np.arange(v.size) / sample_rate
    use = np.zeros(v.size, dtype=bool)
    use[np.flatnonzero((t > skip) & np.isfinite(z))[::max(1, int(decimate))]] = True
    if use.sum() < 10 or np.ptp(z[use]) <= 0.0:
        raise TubeFitError('the mechanics fit needs 10 or more samples with spread after skip')
    scale = float(np.ptp(z[use]))

    def residual(logp: NDArray[np.float64]) -> NDArray[np.float64]:
        p = _with(base, np.exp(logp), sample_rate)
        model = simulate_strain(v, sample_rate, p) * p.z0
        r = (model[use] - z[use]) / scale
        return np.where(np.isfinite(r), r, 1.0e3)

    from scipy.optimize import least_squares  # here: de_run starts without scipy.optimize

    sol = least_squares(residual, np.log(np.asarray(start, dtype=float)), x_scale=1.0,
                        diff_step=1e-3, max_nfev=200)
    params = _with(base, np.exp(sol.x), sample_rate)
    err = residual(sol.x)
    return params, float(np.sqrt(np.mean(err * err)) * 100.0)


def fit_leakage(voltage_p: ArrayLike, current: ArrayLike, capacitance_rate: ArrayLike) -> float:
    """G = 1 / R_l, S, from ``i - v_p dC/dt = G v_p`` by least squares."""
    v = np.asarray(voltage_p, dtype=float)
    rest = np.asarray(current, dtype=float) - v * np.asarray(capacitance_rate, dtype=float)
    ok = np.isfinite(v) & np.isfinite(rest)
    den = float(np.sum(v[ok] * v[ok]))
    if den <= 0.0:
        raise TubeFitError('the leakage fit needs a non-zero voltage')
    return max(float(np.sum(rest[ok] * v[ok]) / den), 1e-18)


def fit_tube_ekf(voltage: ArrayLike, current: ArrayLike, displacement: ArrayLike,
                 capacitance: ArrayLike, sample_rate: float, *, skip: float = 0.0,
                 length: float = TUBE_LENGTH, series_resistance: float = TUBE_SERIES_RESISTANCE,
                 volume: float = TUBE_VOLUME, decimate: int = 1) -> TubeEkfFit:
    """
    The whole fit from per-sample arrays: terminal voltage (V) and current (A), the laser's
    elongation (m) and the true capacitance (F), NaN where a truth value is missing; ``length``
    L = z_0 (m), ``series_resistance`` R_s (ohm), ``volume`` V (m^3, fixed).
    """
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    z = np.asarray(displacement, dtype=float)
    c = np.asarray(capacitance, dtype=float)
    c_p0, kappa, c_err = fit_capacitance_law(z, c, length)
    vp = v - series_resistance * i  # stack Eq. (12)
    known = np.isfinite(c)
    if known.sum() < 3:
        raise TubeFitError('too few capacitance values')
    idx = np.arange(c.size)
    c_full = np.interp(idx, idx[known], c[known])
    g = fit_leakage(vp, i, np.gradient(c_full) * sample_rate)
    base = StackParameters(volume=volume, z0=length, c_p0=c_p0, kappa=kappa,
                           tau_p=c_p0 / g, r_s=series_resistance, n_layers=1)
    params, err = fit_mechanics(vp, z, sample_rate, base, skip=skip, decimate=decimate)
    return TubeEkfFit(params=params, capacitance_error=c_err, model_error_percent=err,
                      leakage_conductance=g, n_samples=int(v.size))


def fit_from_bag(bag: Path | str, *, skip: float) -> TubeEkfFit:
    """The fit from a tube bag, each block's truth at its last sample, after ``skip`` s."""
    from de_bringup.analysis.tube import SAMPLE_TOPICS
    from de_bringup.analysis.tube import terminal_samples
    from de_bringup.analysis.tube import TUBE_TOPICS
    from de_rosbag.reader import read_topics

    read = read_topics(bag, {**SAMPLE_TOPICS, '/truth': TUBE_TOPICS['/truth']}, as_run=True)
    s = terminal_samples(read)
    v_idx = s['index'].astype(np.int64)
    truth = read['/truth']
    n = s['voltage'].size
    rate = float(round(1.0 / np.median(np.diff(s['t'][:64]))))
    z = np.full(n, math.nan)
    c = np.full(n, math.nan)
    pos = np.searchsorted(v_idx[:n], truth['last_index'].astype(np.int64))
    ok = (pos < n)
    ok[ok] &= v_idx[pos[ok]] == truth['last_index'].astype(np.int64)[ok]
    z[pos[ok]] = truth['displacement'][ok]
    c[pos[ok]] = truth['capacitance'][ok]
    return fit_tube_ekf(s['voltage'], s['current'], z, c, rate, skip=skip)


def write_parameter_file(fit: TubeEkfFit, path: Path, *, source: str,
                         extra: dict | None = None) -> Path:
    """The fit as a ROS 2 parameter file, an ``ekf_estimator`` section (+ ``extra``)."""
    params = {**fit.parameters(), **(extra or {})}
    doc = {'/**/ekf_estimator': {'ros__parameters': params}}
    header = (f'# The stack EKF\'s model fitted to the tube (de_bringup.analysis.tube_ekf_fit) '
              f'from '
              f'{source}:\n# C(eps) residual {fit.capacitance_error:.2e} RMS, open-loop model '
              f'{fit.model_error_percent:.2f} % RMS of the range.\n')
    path.write_text(header + yaml.safe_dump(doc, sort_keys=True))
    return path
