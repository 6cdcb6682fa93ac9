"""
The stack EKF with the charge as a fifth state, corrected from the voltage while the load holds.

Beyond stack paper Sections 3, 5.2: state ``[eps, d(eps)/dt, eps_E1, sigma_load, q_p]``, the charge
predicted by stack Eq. (10) with the current's noise as process noise, the output (stack Eq. 12,
13) at mid-sample, the charge corrected only while zeta (restarted at ``zeta_high`` by an output
misfit, decaying with ``settle`` to ``zeta_steady``) is at most ``charge_zeta``. Why:
docs/STACK.md, "The charge-state variant".
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from de_node_common import jit
from de_self_sensing import charge_state_kernel
from de_models import stack as mat
from de_self_sensing.ekf_config import divergence
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
from de_self_sensing.ekf_config import GapResume
from de_self_sensing.ekf_config import state_estimate
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import check_block
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.ekf_model import rest_charge_and_strain
from de_self_sensing.ekf_model import state_derivative
from de_self_sensing.ekf_model import state_jacobian
from de_self_sensing.ekf_zeta_schedule import output_misfit
from de_models.stack import StackParameters


@dataclasses.dataclass(frozen=True)
class ChargeStateConfig:
    """What the charge-state filter adds to :class:`~de_self_sensing.ekf_config.EkfConfig`."""

    current_noise: float = 2.0e-6  # RMS noise of one current sample, A (the bench's)
    initial_charge_std: float = 1.0e-9  # standard deviation of the initial charge, C
    zeta_steady: float = 1.0e-6  # zeta while the load holds
    threshold: float = 5.0  # block-mean output misfit of a load change, in sqrt(R / n)
    settle: float = 5.0e-3  # time constant of zeta's decay to zeta_steady, s
    charge_zeta: float = 1.0e-4  # the charge is corrected only while zeta is at most this

    def __post_init__(self) -> None:
        for name in ('current_noise', 'initial_charge_std', 'zeta_steady', 'threshold',
                     'settle', 'charge_zeta'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f'ChargeStateConfig.{name} must be finite and > 0, got {value!r}'
                raise EkfError(msg)


class ChargeStateEkf:
    """
    The five-state EKF of the module docstring, block by block like the paper's filter:
    ``implementation`` ``'reference'`` (the numpy recursion below), ``'kernel'``
    (:func:`de_self_sensing.charge_state_kernel.run_block`, within 1e-12 of it) or ``'auto'``.
    """

    def __init__(self, config: EkfConfig | None = None,
                 charge_config: ChargeStateConfig | None = None,
                 params: StackParameters | None = None, *,
                 implementation: Literal['auto', 'kernel', 'reference'] = 'auto') -> None:
        self.charge_config = charge_config if charge_config is not None else ChargeStateConfig()
        self.params = params if params is not None else StackParameters()
        if implementation not in ('auto', 'kernel', 'reference'):
            msg = f"implementation must be 'auto', 'kernel' or 'reference', got {implementation!r}"
            raise EkfError(msg)
        self.kernel = implementation == 'kernel' or (implementation == 'auto' and jit.AVAILABLE)
        self.config = config if config is not None else EkfConfig()
        cfg = self.config
        self.x = np.array([*cfg.initial_state, cfg.initial_charge], dtype=float)
        self.P = np.diag([*cfg.initial_covariance, self.charge_config.initial_charge_std ** 2])
        self._i_prev = 0.0  # the current over the previous sample, A
        self._since = math.inf  # s since the last misfit
        self.zeta = cfg.zeta_low
        self.misfit = 0.0  # the last block's misfit, in units of its noise
        self._carry = np.zeros(5)

    @property
    def config(self) -> EkfConfig:
        """The paper's filter settings; replacing them keeps the state (a live change)."""
        return self._config

    @config.setter
    def config(self, config: EkfConfig) -> None:
        self._config = cfg = config
        ccfg, prm = self.charge_config, self.params
        integ = ChargeIntegrator(prm.tau_p, cfg.sample_rate)
        self._a, self._b = integ.decay, integ.gain  # stack Eq. (10), per sample
        self._q_noise = np.zeros((5, 5))
        self._q_noise[:4, :4] = np.asarray(cfg.process_noise, dtype=float)  # stack Eq. (40)
        self._q_charge = (self._b * ccfg.current_noise) ** 2  # C^2 per sample
        self._consts = np.array([
            cfg.sample_time, cfg.measurement_noise, prm.kappa, prm.gamma1,
            prm.youngs_modulus / 3.0, prm.eta_e, prm.e1, prm.e1 / prm.eta1,
            1.0 / (prm.volume * prm.c_p0), 1.0 / prm.c_p0, self._a, self._b, self._q_charge,
            cfg.zeta_low, cfg.zeta_high, cfg.zeta_switch_charge, ccfg.zeta_steady, ccfg.settle,
            ccfg.charge_zeta, cfg.min_charge])

    def _zeta(self, charge: float) -> float:
        """Q's scaling for the next prediction (module docstring, item 3)."""
        cfg, ccfg = self.config, self.charge_config
        if abs(charge) <= cfg.zeta_switch_charge:
            return cfg.zeta_low
        return max(ccfg.zeta_steady, cfg.zeta_high * math.exp(-self._since / ccfg.settle))

    def _sample(self, y: float, current: float) -> bool:
        """Predict to this sample and correct with its output; True if corrected."""
        cfg, prm = self.config, self.params
        t = cfg.sample_time
        x, q = self.x, float(self.x[4])
        zeta = self._zeta(q)
        # prediction: explicit Euler of stack Eq. (13), Phi = I + A T (stack Eq. 16, 17)
        phi = np.eye(5)
        phi[:4, :4] += t * state_jacobian(x[:4], q, prm)
        phi[1, 4] = t * prm.gamma1 / (1.0 - x[0]) * 2.0 * q / (
            prm.volume * float(mat.capacitance(x[0], prm)))  # d(eps'')/dq, stack Eq. (13)
        phi[4, 4] = self._a
        xp = np.empty(5)
        xp[:4] = x[:4] + t * state_derivative(x[:4], q, prm)
        xp[4] = self._a * q + self._b * self._i_prev  # stack Eq. (10)
        noise = zeta * self._q_noise
        noise[4, 4] = self._q_charge
        pp = phi @ self.P @ phi.T + noise
        self.zeta, self.x, self.P = zeta, xp, pp
        if abs(xp[4]) < cfg.min_charge:  # stack Eq. (15): not observable
            return False
        # correction at the mid-sample charge (item 2): y = (1 - eps)^kappa q / C_p,0
        s_k = (1.0 - xp[0]) ** prm.kappa
        q_mid = xp[4] + 0.5 * self._b * current
        h = np.array([-prm.kappa * s_k / (1.0 - xp[0]) * q_mid / prm.c_p0, 0.0, 0.0, 0.0,
                      s_k / prm.c_p0])  # stack Eq. (18) and the charge's entry
        ph = pp @ h
        gain = ph / (float(h @ ph) + cfg.measurement_noise)
        if zeta > self.charge_config.charge_zeta:
            gain[4] = 0.0  # the load is being found: the charge is not corrected (item 3)
        self.x = xp + gain * (y - s_k * q_mid / prm.c_p0)
        ikh = np.eye(5) - np.outer(gain, h)
        self.P = ikh @ pp @ ikh.T + cfg.measurement_noise * np.outer(gain, gain)  # Joseph
        return True

    def step_block(self, voltage: ArrayLike, current: ArrayLike) -> EkfEstimate:
        """Test v_DE,m (V), i_DE,m (A) for a load change, filter per sample; the end estimate."""
        v, i = check_block(voltage, current)
        cfg, prm = self.config, self.params
        integ = ChargeIntegrator(prm.tau_p, cfg.sample_rate, float(self.x[4]))
        q = integ.integrate(np.r_[self._i_prev, i])[1:]  # stack Eq. (10), q[k] of the block
        self.misfit = output_misfit(v, i, q + 0.5 * self._b * i, float(self.x[0]), prm,
                                    cfg.measurement_noise)
        if self.misfit > self.charge_config.threshold:
            self._since = 0.0
        if self.kernel:
            carry = self._carry
            carry[0], carry[1] = self._i_prev, self._since
            charge_state_kernel.run_block(v - prm.r_s * i, i, self.x, self.P, carry,
                                          self._consts, self._q_noise)
            self._i_prev, self._since, self.zeta = float(carry[0]), float(carry[1]), float(
                carry[2])
            return self.estimate(bool(carry[4]), int(carry[3]))
        held = 0
        corrected = True
        for vk, ik in zip(v.tolist(), i.tolist()):
            corrected = self._sample(vk - prm.r_s * ik, ik)  # stack Eq. (12)
            held += not corrected
            self._i_prev = ik
            self._since += cfg.sample_time
        return self.estimate(corrected, held)

    def reset_state(self, strain: float | None = None) -> None:
        """Restart the mechanics (at ``strain``, 1, or the initial state), keeping the charge."""
        cfg = self.config
        x = np.array(cfg.initial_state, dtype=float)
        if strain is not None:
            x[0] = x[2] = float(strain)
        self.x[:4] = x
        p_qq = float(self.P[4, 4])
        self.P = np.diag([*cfg.initial_covariance, p_qq])

    def resume_after_gap(self, voltage: ArrayLike, current: ArrayLike, missing: int,
                         tolerance: float) -> GapResume:
        """
        Resume after ``missing`` samples as the paper's filter does (``resume_after_gap``),
        the current's random walk over the gap added to the charge's variance; zeta restarts.
        """
        v, i = check_block(voltage, current)
        cfg, prm = self.config, self.params
        decay = self._a ** max(int(missing), 0)  # stack Eq. (10) with the current unknown
        integrated = float(self.x[4]) * decay
        measured, strain = rest_charge_and_strain(v, i, prm, cfg.sample_rate,
                                                  strain=float(self.x[0]),
                                                  load_tension=float(self.x[3]))
        scale = max(abs(measured), abs(integrated), cfg.min_charge)
        reanchor = abs(measured - integrated) > tolerance * scale
        if reanchor:
            self.x = np.array([strain, 0.0, 0.0, self.x[3], measured])
            self.P = np.diag([*cfg.initial_covariance, self.charge_config.initial_charge_std ** 2])
        elif missing > 0:
            self.x[4] = integrated
            self.P[4, 4] += max(int(missing), 0) * self._q_charge
        if missing > 0 or reanchor:
            self._i_prev = 0.0
            self._since = 0.0
        return GapResume(int(missing), integrated, measured, reanchor)

    def diverged(self, max_strain: float = 0.5, max_tension: float = 1.0e8) -> str:
        """Why the state is not physical, or '' (the limits of the paper's filter)."""
        return divergence(self.x, self.P, max_strain, max_tension)

    def estimate(self, observable: bool = True, held: int = 0) -> EkfEstimate:
        """The estimate at the current state (the fields of ``StrainEstimate``)."""
        return state_estimate(self.x, self.P[:4, :4].copy(), float(self.x[4]), self.params,
                              observable, held, self.zeta)
