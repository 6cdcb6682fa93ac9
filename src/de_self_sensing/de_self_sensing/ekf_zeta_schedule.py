"""
The paper's stack EKF with zeta switched by the innovation instead of the charge alone (no ROS).

Hoffstadt & Maas (2019), Section 5.2 (``papers/001_ecc4d4a109eb0710.txt``, line 372): with
``Q = zeta Q_40`` (stack Eq. 40), zeta = 1e-3 suppresses the voltage noise but follows a load
too slowly, zeta = 1 follows it but passes the noise; the paper switches from 1e-3 to 1 at
5 uAs. Here the filter of :mod:`de_self_sensing.ekf_filters` runs unchanged, block by block,
with ``zeta_high`` chosen per block:

* ``zeta_high`` (the paper's 1) for ``hold`` seconds after a block whose output misfits the
  estimate: the mean over the block of ``y_m - g(x, q)`` (stack Eq. 12, 13: the measured
  ``v_DE,m - R_s i_DE,m`` against ``(1 - eps)^kappa q / C_p,0`` with the strain of the
  estimate before the block and the charge of stack Eq. 10 at each sample) beyond
  ``threshold`` times its noise ``sqrt(R / n)``: a load change moves the strain, and so the
  voltage at a given charge (2 N on Fig. 7's stack: about 50 V against 0.45 V on 20 samples);
* ``zeta_steady`` otherwise (the load held: stronger noise suppression).

Below the switch charge of 5 uAs the filter's own ``zeta_low`` applies as in the paper (or
``zeta_steady`` in steady blocks, where that is smaller).
What it cannot remove: the charge of stack Eq. 10 integrates the current's noise (a random
walk), and one voltage cannot tell a charge error from a load (``v_p = q / C_p(eps)``, with
``eps`` set by both, stack Eq. 19), so that strain error stays.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_models import stack as mat
from de_self_sensing.ekf_filters import EkfConfig
from de_self_sensing.ekf_filters import EkfEstimate
from de_self_sensing.ekf_filters import Implementation
from de_self_sensing.ekf_filters import make_ekf
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import check_block
from de_self_sensing.ekf_model import EkfError
from de_models.stack import StackParameters


def output_misfit(voltage: NDArray[np.float64], current: NDArray[np.float64],
                  charge: NDArray[np.float64], strain: float, params: StackParameters,
                  measurement_noise: float) -> float:
    """
    How far a block's output lies from the estimate, in units of its noise.

    ``|mean(y_m - g)| / sqrt(R / n)`` with ``y_m = v_DE,m - R_s i_DE,m`` (stack Eq. 12) and
    ``g = q / C_p(eps)`` (stack Eq. 13) at the estimate's strain, held over the block.

    :param voltage: measured terminal voltage, V, shape (n,).
    :param current: measured current, A, same samples.
    :param charge: the charge each sample's output is read at, C, same samples.
    :param strain: the estimated strain before the block, 1.
    :param params: stack parameters.
    :param measurement_noise: R, V^2.
    """
    predicted = charge / mat.capacitance(strain, params)
    residual = float(np.mean(voltage - params.r_s * current - predicted))
    return abs(residual) / math.sqrt(measurement_noise / voltage.size)


@dataclasses.dataclass(frozen=True)
class ZetaSchedule:
    """
    When the filter runs at which zeta above the switch charge.

    :param zeta_steady: zeta while the load is held, > 0, <= the filter's zeta_high.
    :param threshold: block-mean output misfit that marks a load change, in units of its
        noise sqrt(R / n), > 0.
    :param hold: time zeta_high is kept after the last marked block, s, >= 0.
    """

    zeta_steady: float = 1.0e-3
    threshold: float = 5.0
    hold: float = 20.0e-3

    def __post_init__(self) -> None:
        for name, ok in (('zeta_steady', self.zeta_steady > 0.0),
                         ('threshold', self.threshold > 0.0), ('hold', self.hold >= 0.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                msg = f'ZetaSchedule.{name} out of range, got {value!r}'
                raise EkfError(msg)


class ScheduledZetaEkf:
    """
    The paper's EKF with zeta_high switched per block by the output misfit (module docstring).

    :param config: the paper's filter settings; its ``zeta_high`` is the zeta after a load
        change.
    :param schedule: the steady zeta, the threshold and the hold time.
    :param params: the estimator's stack parameters (Table 1).
    :param implementation: the filter's implementation (:func:`make_ekf`).
    """

    def __init__(self, config: EkfConfig | None = None, schedule: ZetaSchedule | None = None,
                 params: StackParameters | None = None, *,
                 implementation: Implementation = 'unrolled') -> None:
        self.config = config if config is not None else EkfConfig()
        self.schedule = schedule if schedule is not None else ZetaSchedule()
        self.params = params if params is not None else StackParameters()
        if self.schedule.zeta_steady > self.config.zeta_high:
            msg = (f'ZetaSchedule.zeta_steady ({self.schedule.zeta_steady!r}) must not exceed '
                   f'zeta_high ({self.config.zeta_high!r})')
            raise EkfError(msg)
        self._tracking = self.config
        steady = self.schedule.zeta_steady
        self._steady = dataclasses.replace(self.config, zeta_high=steady,
                                           zeta_low=min(self.config.zeta_low, steady))
        self.ekf = make_ekf(self._tracking, self.params, implementation=implementation)
        # the filter's own charge of stack Eq. (10), followed alongside to predict the output
        self._charge = ChargeIntegrator(self.params.tau_p, self.config.sample_rate,
                                        self.config.initial_charge)
        self._left = 0.0  # s of zeta_high still held
        self.misfit = 0.0  # the last block's mean output misfit, in units of its noise

    def step_block(self, voltage: ArrayLike, current: ArrayLike) -> EkfEstimate:
        """
        Choose zeta_high for the block, then run the paper's filter on it.

        :param voltage: measured terminal voltage v_DE,m, V, shape (n,).
        :param current: measured terminal current i_DE,m, A, shape (n,), same samples.
        :returns: the filter's estimate at the block's last sample.
        """
        v, i = check_block(voltage, current)
        prm, cfg = self.params, self.config
        q = self._charge.integrate(i)  # stack Eq. (10)
        self.misfit = output_misfit(v, i, q, float(self.ekf.state[0]), prm,
                                    cfg.measurement_noise)
        if self.misfit > self.schedule.threshold:
            self._left = self.schedule.hold
        self.ekf.config = self._tracking if self._left > 0.0 else self._steady
        self._left = max(self._left - v.size / cfg.sample_rate, 0.0)
        return self.ekf.step_block(v, i)
