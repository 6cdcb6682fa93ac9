"""
The stack EKF's model fitted to the tube (cross pairing ``cross_tube_ekf_open_0.05``; no rclpy).

The stack EKF (Hoffstadt & Maas 2019, ``papers/001_ecc4d4a109eb0710.txt``, stack Eq. 7, 10-13)
needs no probe: it integrates the charge from the current (stack Eq. 10), reads the capacitance
from ``v_p / q`` and the mechanics from its model. To run it on the tube of
``papers/000_5ecb031110125d4a.txt`` its :class:`StackParameters` are fitted here to a tube
calibration run (voltage, current and the laser's displacement and true capacitance per
block), with ``scipy.optimize``.

Mapping of the tube onto the stack's terms (the choice of this module):

* strain ``eps = z / L`` with ``z`` the tube's elongation and ``L`` = 110 mm its free length
  (the bench's ``truth.strain``). The stack's strain is a compression, the tube's an
  elongation; both are the actuated direction, in which C grows, so the sign is kept: eps > 0
  when the tube lengthens. ``z_0 = L``, so the EKF's ``displacement = eps z_0`` is the
  elongation in metres, the quantity the laser measures.
* ``C_p(eps) = C_p,0 / (1 - eps)^kappa``, stack Eq. (7), fitted to the true capacitance against the
  laser (linear least squares on ``ln C = ln C_p,0 - kappa ln(1 - eps)``): the tube's C rises
  by ~3.7 % over 0.64 mm, so kappa is ~6, not the stack's 1.85.
* mechanics, stack Eq. (3), (6), (13): Y, eta_E, E_1, eta_1 fitted (log-scaled, ``least_squares``)
  so that the model driven by the measured ``v_p = v - R_s i`` reproduces the laser after the
  first period. V is fixed to the tube's electroded wall volume ``2 pi R H h`` (0.96 cm^3):
  V and the moduli enter only as ``Y V``, ``eta_E V``, ... (stack Eq. 4, 13: ``gamma_1`` times a
  tension), so one of them must be fixed. The tube's inertia is negligible (its truth model
  has none); ``m_B`` is set so that the inertial pole ``gamma_1 eta_E`` sits at
  ``INERTIAL_POLE`` = 0.5 f_s rad/s: above the tube's mechanics (low-pass below 8 Hz) and
  inside the stability of the EKF's explicit Euler step at f_s (``|1 + s T| < 1``).
* sigma_load = 0: the 20 g weight is part of the rest state (eps = 0 at 0 V).
* ``tau_p = C_p,0 R_l`` (stack Eq. 9) with the leakage conductance fitted to the current
  (``i - v_p dC/dt = G v``, least squares), ``R_s = 2 R_e`` given (the tube's electrode
  resistances; the EKF subtracts ``R_s i``, stack Eq. 12).

The tube is not a stack: it has two creep time scales and a hoop mode, the EKF one Maxwell
element; the fit leaves a residual that the filter's measurement update has to correct.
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
    The fitted model and how well it fits.

    :param params: the EKF's stack parameters for the tube.
    :param capacitance_error: RMS relative residual of the C(eps) fit, 1.
    :param model_error_percent: RMS(laser - open-loop model) / ptp(laser) after ``skip``, %.
    :param leakage_conductance: fitted G = 1 / R_l, S.
    :param n_samples: samples used by the mechanics fit.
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
    C_p,0 and kappa of stack Eq. (7) from paired elongation and capacitance samples.

    :param displacement: elongation z, m.
    :param capacitance: capacitance at the same instants, F, > 0.
    :param length: L, m: eps = z / L.
    :returns: (C_p,0 in F, kappa, RMS relative residual).
    :raises TubeFitError: fewer than 3 finite pairs, or no spread in z.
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
    """
    m_B that puts the inertial pole gamma_1 eta_E at INERTIAL_POLE f_s, kg (stack Eq. 13).

    :param params: the parameters (V, z_0, eta_E used).
    :param sample_rate: f_s, Hz.
    """
    pole = INERTIAL_POLE * sample_rate
    eta = max(params.eta_e, 1.0)
    return params.volume * eta / (pole * params.z0 * params.z0)  # gamma_1 = V / (m z_0^2)


def simulate_strain(voltage_p: ArrayLike, sample_rate: float,
                    params: StackParameters) -> NDArray[np.float64]:
    """
    Strain of the EKF's model (stack Eq. 13, sigma_load = 0) driven by v_p, explicit Euler at f_s.

    The charge is ``q = C_p(eps) v_p`` (stack Eq. 7, 12), the step the EKF predicts with (stack
    Eq. 17).

    :param voltage_p: voltage across C_p at each sample, V.
    :param sample_rate: f_s, Hz.
    :param params: the model.
    :returns: eps at each sample (before the sample's voltage acts), 1; inf if it diverges.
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
    Y, eta_E, E_1, eta_1 (and m_B from them) that make the model follow the displacement.

    :param voltage_p: v_p at each sample, V.
    :param displacement: measured elongation at each sample, m (NaN where none).
    :param sample_rate: f_s, Hz.
    :param base: the other parameters (C_p,0, kappa, V, z_0 = L, ...).
    :param skip: seconds at the start left out of the residual (the first period).
    :param start: initial guess of (Y, eta_E, E_1, eta_1).
    :param decimate: use every n-th finite displacement sample in the residual.
    :returns: (the fitted parameters, RMS(z - model) / ptp(z) after skip in %).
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
    """
    Leakage conductance G = 1 / R_l from ``i - v_p dC/dt = G v_p`` (least squares), S.

    :param voltage_p: v_p at each sample, V.
    :param current: measured current, A.
    :param capacitance_rate: dC/dt at each sample, F/s.
    :raises TubeFitError: no voltage.
    """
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
    The whole fit from per-sample arrays (NaN where a truth value is missing).

    :param voltage: measured terminal voltage, V.
    :param current: measured terminal current, A.
    :param displacement: laser elongation, m.
    :param capacitance: true capacitance, F.
    :param sample_rate: f_s, Hz.
    :param skip: seconds left out of the mechanics residual.
    :param length: L = z_0, m.
    :param series_resistance: R_s, ohm.
    :param volume: V, m^3 (fixed, see the module docstring).
    :param decimate: residual decimation of the mechanics fit.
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
    """
    The fit from a tube bench bag (``voltage``, ``current``, ``truth``).

    The truth of each block (laser, true C) is placed at the block's last sample.

    :param bag: the bag directory.
    :param skip: seconds left out of the mechanics residual.
    """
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
    """
    Write the fit as a ROS 2 parameter file with an ``ekf_estimator`` section.

    :param fit: the fit.
    :param path: the file.
    :param source: where the data came from (a comment).
    :param extra: more ``ekf_estimator`` parameters (filter tuning).
    """
    params = {**fit.parameters(), **(extra or {})}
    doc = {'/**/ekf_estimator': {'ros__parameters': params}}
    header = (f'# The stack EKF\'s model fitted to the tube (de_bringup.analysis.tube_ekf_fit) '
              f'from '
              f'{source}:\n# C(eps) residual {fit.capacitance_error:.2e} RMS, open-loop model '
              f'{fit.model_error_percent:.2f} % RMS of the range.\n')
    path.write_text(header + yaml.safe_dump(doc, sort_keys=True))
    return path
