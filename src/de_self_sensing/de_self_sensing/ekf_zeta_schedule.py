"""
The paper's stack EKF with zeta switched by the innovation instead of the charge alone (no ROS).

Beyond stack paper Section 5.2: the filter runs unchanged, with ``zeta_high`` for ``hold`` s after
a block whose mean output misfit (``y_m - g(x, q)``, Eq. 12, 13) exceeds ``threshold`` sqrt(R / n),
``zeta_steady`` otherwise, ``zeta_low`` below the switch charge. Why: docs/STACK.md, "zeta
scheduled by the innovation".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike
from numpy.typing import NDArray

from de_models import stack as mat
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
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
    How far a block's output lies from the estimate, in units of its noise: ``|mean(y_m -
    g)| / sqrt(R / n)``, ``y_m = v_DE,m - R_s i_DE,m`` (stack Eq. 12; V, A) and ``g = q /
    C_p(eps)`` (stack Eq. 13) at the charge ``q`` (C) of each sample and the strain before it.
    """
    predicted = charge / mat.capacitance(strain, params)
    residual = float(np.mean(voltage - params.r_s * current - predicted))
    return abs(residual) / math.sqrt(measurement_noise / voltage.size)


@dataclasses.dataclass(frozen=True)
class ZetaSchedule:
    """When the filter runs at which zeta above the switch charge."""

    zeta_steady: float = 1.0e-3  # zeta while the load holds, > 0, <= the filter's zeta_high
    threshold: float = 5.0  # block-mean output misfit of a load change, in sqrt(R / n), > 0
    hold: float = 20.0e-3  # s zeta_high is kept after the last marked block, >= 0

    def __post_init__(self) -> None:
        for name, ok in (('zeta_steady', self.zeta_steady > 0.0),
                         ('threshold', self.threshold > 0.0), ('hold', self.hold >= 0.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and ok):
                msg = f'ZetaSchedule.{name} out of range, got {value!r}'
                raise EkfError(msg)


class ScheduledZetaEkf:
    """The paper's EKF, zeta_high (``config``'s) switched per block by the output misfit."""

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
        """Choose zeta_high for the block of v_DE,m (V), i_DE,m (A), then run the filter on it."""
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
