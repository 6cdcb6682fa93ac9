"""
The stack EKF's settings and its estimate, shared by every filter (no ROS here).

Stack paper Section 5.2, Table 1: ``R = 4 V^2``, ``Q = zeta Q_40`` (stack Eq. 40 as printed, not
positive semidefinite; :func:`nearest_psd` projects it), zeta switched by the charge, ``q_p,min``
(Eq. 15), the initial state and covariance (docs/STACK.md, "The EKF estimator"); the estimate at a
state (Eq. 7, 11, 13, 21), a gap's resume, the divergence check.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_models import stack as mat
from de_self_sensing.ekf_model import EkfError
from de_models.stack import StackParameters

# stack Eq. (40) as printed (decimal commas read as points), zeta = 1.
PAPER_PROCESS_NOISE: tuple[tuple[float, ...], ...] = (
    (4.8e-8, -1.7e-9, -2.2e-8, -9.3e-4),
    (-1.7e-9, 4.9e-5, 1.5e-4, 4.4e-1),
    (-2.2e-8, 1.5e-4, 1.6e-9, -1.7e-5),
    (-9.3e-4, 4.4e-1, -1.7e-5, 7.6e4),
)


def nearest_psd(matrix: ArrayLike) -> NDArray[np.float64]:
    """The nearest symmetric positive semidefinite matrix (Frobenius): eigenvalues clipped at 0."""
    m = np.asarray(matrix, dtype=float)
    m = 0.5 * (m + m.T)
    w, v = np.linalg.eigh(m)
    out = (v * np.clip(w, 0.0, None)) @ v.T
    return 0.5 * (out + out.T)


@dataclasses.dataclass(frozen=True)
class EkfConfig:
    """Configuration of the EKF (defaults: Section 5.2 and Table 1 of the paper)."""

    sample_rate: float = 20.0e3  # f_DSP of voltage and current, Hz, > 0
    measurement_noise: float = 4.0  # R, V^2, > 0 (Table 1: R_w)
    # Q of stack Eq. (40) at zeta = 1, symmetric 4x4 in the state's order (strain, strain
    # rate, Maxwell strain, load tension); default as printed (not positive semidefinite)
    process_noise: tuple[tuple[float, ...], ...] = PAPER_PROCESS_NOISE
    zeta_low: float = 1.0e-3  # zeta at charges up to zeta_switch_charge
    zeta_high: float = 1.0  # zeta above zeta_switch_charge
    zeta_switch_charge: float = 5.0e-6  # C
    min_charge: float = 0.3e-6  # q_p,min, C, >= 0: below it no correction (stack Eq. 15)
    initial_charge: float = 0.0  # on C_p at the first sample, C
    initial_state: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # 1, 1/s, 1, Pa
    initial_covariance: tuple[float, float, float, float] = (1.0e-4, 1.0, 1.0e-4, 1.0e8)  # > 0

    def __post_init__(self) -> None:
        for name in ('sample_rate', 'measurement_noise', 'zeta_low', 'zeta_high'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'EkfConfig.{name} must be finite and > 0, got {value!r}'
                raise EkfError(msg)
        for name in ('zeta_switch_charge', 'min_charge'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                msg = f'EkfConfig.{name} must be finite and >= 0 C, got {value!r}'
                raise EkfError(msg)
        if self.zeta_low > self.zeta_high:
            msg = (f'EkfConfig.zeta_low ({self.zeta_low!r}) must not exceed zeta_high '
                   f'({self.zeta_high!r}): Q grows with the charge (Section 5.2)')
            raise EkfError(msg)
        if not math.isfinite(self.initial_charge):
            msg = f'EkfConfig.initial_charge must be finite, got {self.initial_charge!r}'
            raise EkfError(msg)
        q = np.asarray(self.process_noise, dtype=float)
        if q.shape != (4, 4) or not np.all(np.isfinite(q)) or not np.allclose(q, q.T):
            msg = f'EkfConfig.process_noise must be a finite symmetric 4x4 matrix, got {q!r}'
            raise EkfError(msg)
        x0 = np.asarray(self.initial_state, dtype=float)
        if x0.shape != (4,) or not np.all(np.isfinite(x0)) or not x0[0] < 1.0:
            msg = f'EkfConfig.initial_state must be 4 finite values, strain < 1, got {x0!r}'
            raise EkfError(msg)
        p0 = np.asarray(self.initial_covariance, dtype=float)
        if p0.shape != (4,) or not np.all(np.isfinite(p0)) or np.any(p0 <= 0.0):
            msg = f'EkfConfig.initial_covariance must be 4 finite values > 0, got {p0!r}'
            raise EkfError(msg)

    @property
    def sample_time(self) -> float:
        """T = 1 / sample_rate, s."""
        return 1.0 / self.sample_rate


class EkfEstimate(NamedTuple):
    """The estimator's view at the last sample of a block (the fields of ``StrainEstimate``)."""

    strain: float  # eps_z, 1 (compression positive)
    strain_rate: float  # d(eps_z)/dt, 1/s (NaN: not estimated)
    maxwell_strain: float  # eps_E1, 1 (NaN: not estimated)
    load_tension: float  # sigma_load, Pa, tension positive (NaN: not estimated)
    load_force: float  # sigma_load A(eps), N, tension positive (NaN: not estimated)
    displacement: float  # eps z_0, m (compression)
    charge: float  # q_p, C
    energy: float  # U_c,diel = q^2 / (2 C_p(eps)), J (stack Eq. 11)
    capacitance: float  # C_p(eps), F (stack Eq. 7)
    voltage_p: float  # q / C_p(eps), V
    covariance: NDArray[np.float64]  # 4x4 state covariance (empty: sensor-based)
    observable: bool  # False: the last sample was not corrected (|q| < q_p,min)
    held_samples: int  # samples of the block without correction
    zeta: float  # the Q scaling at the last sample (NaN: sensor-based)


@dataclasses.dataclass(frozen=True)
class GapResume:
    """How a filter resumed after samples that never arrived (``resume_after_gap``)."""

    missing: int  # samples that never arrived
    integrated: float  # the charge carried across the gap (leakage applied), C
    measured: float  # the charge the first block's voltage gives at rest, C
    reanchored: bool  # True: they disagreed, charge and strain re-anchored at ``measured``


def state_estimate(x: Sequence[float], p: NDArray[np.float64], q: float,
                   params: StackParameters, observable: bool, held: int,
                   zeta: float) -> EkfEstimate:
    """
    The estimate at state ``x`` (stack Eq. 13; covariance ``p``, kept) and charge ``q`` (C):
    load force (stack Eq. 21), displacement, C_p (stack Eq. 7), energy (stack Eq. 11), v_p.
    """
    e = float(x[0])
    c_p = float(mat.capacitance(e, params))
    return EkfEstimate(
        strain=e, strain_rate=float(x[1]), maxwell_strain=float(x[2]),
        load_tension=float(x[3]), load_force=float(x[3] * mat.area(e, params)),
        displacement=e * params.z0, charge=q, energy=0.5 * q * q / c_p, capacitance=c_p,
        voltage_p=q / c_p, covariance=p, observable=observable,
        held_samples=held, zeta=zeta)


def divergence(x: NDArray[np.float64], p: NDArray[np.float64], max_strain: float,
               max_tension: float) -> str:
    """
    Why state ``x`` (stack Eq. 13) and covariance ``p`` are not physical (non-finite, a
    negative variance, |strain| > max_strain, |tension| > max_tension Pa), or ''.
    """
    if not (np.isfinite(x).all() and np.isfinite(p).all()):
        return 'non-finite state or covariance'
    if np.any(np.diag(p) < 0.0):
        return 'negative variance in the covariance'
    if abs(x[0]) > max_strain or abs(x[2]) > max_strain:
        return f'strain {x[0]:.3g} / Maxwell strain {x[2]:.3g} beyond +-{max_strain:g}'
    if abs(x[3]) > max_tension:
        return f'load tension {x[3]:.3g} Pa beyond +-{max_tension:g} Pa'
    return ''
