"""
The stack model the EKF runs on: state-space form, Jacobians, charge from the current (no ROS).

Hoffstadt & Maas (2019), Section 3. ``x = [eps, eps_dot, eps_E1, sigma_load]`` (1, 1/s, 1, Pa);
input ``q_p`` by stack Eq. (10), exact under zero-order hold (``q[k+1] = a q[k] + tau_p (1 - a)
i[k]``); ``f`` of stack Eq. (13); output ``g = (1 - eps)^kappa q / C_p,0 = v_p``, measured as
``v_DE - R_s i_DE`` (Eq. 12); Jacobians Eq. (16), (18); ``Phi = I + A T`` (Eq. 17). docs/STACK.md.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_models import stack as mat
from de_models.stack import StackParameters

class EkfError(ValueError):
    """The EKF was configured or fed with a value it cannot take."""


# ---------------------------------------------------------------------------------------
# The model of stack Eq. (13) and its Jacobians, vector form (reference; tests; filterpy).

def state_derivative(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """f_qv(x, q) of stack Eq. (13).
    ``x``: state (strain, strain rate, Maxwell strain, load tension); ``q``: charge on C_p, C;
    returns dx/dt (1/s, 1/s^2, 1/s, Pa/s)."""
    e, ed, ee, sl = np.asarray(x, dtype=float)
    return np.array([
        ed,
        float(mat.strain_acceleration(q, e, ed, ee, sl, params)),  # stack Eq. (13), row 2
        float(mat.maxwell_strain_rate(ed, ee, params)),
        0.0,  # d(sigma_load)/dt = 0 (disturbance model)
    ])


def state_jacobian(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """A_qv = df_qv / dx of stack Eq. (16).
    ``x``: state (strain, strain rate, Maxwell strain, load tension); ``q``: charge on C_p, C."""
    e, ed, ee, sl = np.asarray(x, dtype=float)
    s = 1.0 - e
    g = params.gamma1
    sigma_act = float(mat.actuator_tension(q, e, ed, ee, params))
    d_el = params.kappa * q * q * s ** (params.kappa - 1.0) / (params.volume * params.c_p0)
    a21 = g / s * ((sigma_act - sl) / s - float(mat.elastic_tension_slope(e, params))
                   - d_el)  # stack Eq. (16)
    r = params.e1 / params.eta1
    return np.array([
        [0.0, 1.0, 0.0, 0.0],
        [a21, -g * params.eta_e / s, -g * params.e1 / s, -g / s],
        [0.0, 1.0, -r, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ])


def output(x: ArrayLike, q: float, params: StackParameters) -> float:
    """g_qv(x, q) = (1 - eps)^kappa q / C_p,0 = v_p, V (stack Eq. 13).
    ``x``: state; only the strain enters; ``q``: charge on C_p, C."""
    e = float(np.asarray(x, dtype=float)[0])
    return (1.0 - e) ** params.kappa * q / params.c_p0


def output_jacobian(x: ArrayLike, q: float, params: StackParameters) -> NDArray[np.float64]:
    """c_qv^T = dg_qv / dx, shape (1, 4) (stack Eq. 18).
    ``x``: state; only the strain enters; ``q``: charge on C_p, C."""
    e = float(np.asarray(x, dtype=float)[0])
    h = -params.kappa * (1.0 - e) ** (params.kappa - 1.0) / params.c_p0 * q  # stack Eq. (18)
    return np.array([[h, 0.0, 0.0, 0.0]])


def predicted_state(x: ArrayLike, q: float, params: StackParameters,
                    dt: float) -> NDArray[np.float64]:
    """The prediction step's state, x_p = x + T f(x, q): explicit Euler of stack Eq. (13).
    ``x``: state at the previous sample; ``q``: charge at the previous sample, C; ``dt``: sample
    time T, s."""
    x = np.asarray(x, dtype=float)
    return x + dt * state_derivative(x, q, params)


def transition_matrix(x: ArrayLike, q: float, params: StackParameters,
                      dt: float) -> NDArray[np.float64]:
    """Phi = I + A T (stack Eq. 17), the exact Jacobian of :func:`predicted_state`.
    ``x``: state at the previous sample; ``q``: charge at the previous sample, C; ``dt``: sample
    time T, s."""
    return np.eye(4) + dt * state_jacobian(x, q, params)  # stack Eq. (17)


# ---------------------------------------------------------------------------------------
# Charge from the current, stack Eq. (10).

class ChargeIntegrator:
    """Charge on C_p from the measured current and the leakage, stack Eq. (10), exact under ZOH.
    ``tau_p``: leakage time constant, s; ``sample_rate``: sample rate, Hz; ``initial_charge``:
    charge at the first sample, C."""

    def __init__(self, tau_p: float, sample_rate: float, initial_charge: float = 0.0) -> None:
        self.decay = math.exp(-1.0 / (sample_rate * tau_p))  # a, per sample, stack Eq. (10)
        self.gain = tau_p * (1.0 - self.decay)  # b = tau_p (1 - a), s
        self._q = float(initial_charge)

    @property
    def charge(self) -> float:
        """Charge at the next sample to come, C."""
        return self._q

    @charge.setter
    def charge(self, value: float) -> None:
        self._q = float(value)

    def integrate(self, current: NDArray[np.float64]) -> NDArray[np.float64]:
        """Charges at the samples of a block and advance to the next block.
        ``current``: current samples i[k], A, shape (n,); returns q[k] for the block's samples
        (q[0] is the charge before i[0] acts), C."""
        from scipy.signal import lfilter  # here: the compiled filter's node never imports it

        # y[k] = a y[k-1] + b i[k], y[-1] = q[0]: so y[k] = q[k + 1].  stack Eq. (10)
        after, _ = lfilter([self.gain], [1.0, -self.decay], current, zi=[self.decay * self._q])
        q = np.empty_like(after)
        q[0] = self._q
        q[1:] = after[:-1]
        self._q = float(after[-1])
        return q


def charge_from_voltage(voltage: ArrayLike, current: ArrayLike, strain: float,
                        params: StackParameters, sample_rate: float) -> float:
    """Charge on C_p at a block's first sample from its measured voltage, stack Eq. (10) and (12),
    C.
    Each sample gives ``q_k = C_p(eps) v_p,k`` with ``v_p = v_DE - R_s i_DE``, and the block's
    integrated current ``q_k = a^k q_0 + dq_k``; the least-squares ``q_0`` is returned. ``voltage``
    (V), ``current`` (A): the block's samples; ``strain``: held over the block, 1, < 1;
    ``sample_rate``: Hz."""
    v, i = check_block(voltage, current)
    integ = ChargeIntegrator(params.tau_p, sample_rate, 0.0)
    moved = integ.integrate(i)  # dq_k: the charge the block's own current added by sample k
    w = integ.decay ** np.arange(v.size, dtype=float)
    c_p = float(mat.capacitance(strain, params))
    return float(np.dot(w, c_p * (v - params.r_s * i) - moved) / np.dot(w, w))


def rest_charge_and_strain(voltage: ArrayLike, current: ArrayLike, params: StackParameters,
                           sample_rate: float, *, strain: float,
                           load_tension: float) -> tuple[float, float]:
    """Charge (C, at the first sample) and strain (1) of the stack at rest under ``load_tension``
    (Pa, tension +) that give the measured voltage.
    ``q = C_p(eps) v_p`` (:func:`charge_from_voltage`) and ``eps`` the static strain at ``U = q^2 /
    (2 C_p)`` (stack Eq. 11, 19), iterated from ``strain`` (:func:`de_models.stack.rest_strain`).
    """
    eps = mat.rest_strain(
        lambda e: float(mat.energy_from_charge(
            charge_from_voltage(voltage, current, e, params, sample_rate), e, params)),
        params, strain=strain, sigma_load=load_tension)
    return charge_from_voltage(voltage, current, eps, params, sample_rate), eps


def check_block(voltage: ArrayLike, current: ArrayLike
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One block of measured samples as arrays.
    raises EkfError unless voltage and current are non-empty, 1-D, of one length, finite."""
    v = np.asarray(voltage, dtype=float)
    i = np.asarray(current, dtype=float)
    if v.ndim != 1 or v.shape != i.shape or v.size == 0:
        msg = (f'voltage and current must be non-empty 1-D arrays of one length, got shapes '
               f'{v.shape} and {i.shape}')
        raise EkfError(msg)
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(i))):
        msg = 'voltage and current samples must be finite'
        raise EkfError(msg)
    return v, i
