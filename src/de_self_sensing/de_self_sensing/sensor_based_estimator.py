"""
The paper's sensor-based comparison estimator of the DE stack transducer (no ROS here).

Stack paper, Section 5.2: the strain from the laser, the charge and the load as in
:class:`SensorBasedEstimator`; its estimate has the EKF's form
(:class:`de_self_sensing.ekf_config.EkfEstimate`), so a node publishes either alike.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from de_models import stack as mat
from de_self_sensing.ekf_config import EkfEstimate
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import EkfError
from de_models.stack import StackParameters


class SensorBasedEstimator:
    """
    The strain from the laser, the charge as in the EKF (stack Eq. 10), ``U = q^2 / (2
    C_p(eps))`` (stack Eq. 7, 11), the load from stack Eq. (19) (steady state; NaN with
    ``static_load=False``); strain rate and Maxwell strain NaN, no covariance.
    """

    def __init__(self, params: StackParameters | None = None, sample_rate: float = 20.0e3,
                 initial_charge: float = 0.0, *, static_load: bool = True) -> None:
        if not (math.isfinite(sample_rate) and sample_rate > 0.0):
            msg = f'sample_rate must be finite and > 0 Hz, got {sample_rate!r}'
            raise EkfError(msg)
        self.params = params if params is not None else StackParameters()
        self.static_load = static_load
        self._charge = ChargeIntegrator(self.params.tau_p, sample_rate, initial_charge)

    def step_block(self, current: ArrayLike, strain: float) -> EkfEstimate:
        """One block of current (A) with the laser strain at its last sample (1, < 1)."""
        i = np.asarray(current, dtype=float)
        if i.ndim != 1 or i.size == 0 or not np.all(np.isfinite(i)):
            msg = f'current must be a non-empty finite 1-D array, got shape {i.shape}'
            raise EkfError(msg)
        if not (math.isfinite(strain) and strain < 1.0):
            msg = f'strain must be finite and < 1, got {strain!r}'
            raise EkfError(msg)
        prm = self.params
        q = float(self._charge.integrate(i)[-1])
        c_p = float(mat.capacitance(strain, prm))
        energy = float(mat.energy_from_charge(q, strain, prm))  # stack Eq. (11)
        if self.static_load:
            sigma = float(mat.static_load_tension(energy, strain, prm))  # stack Eq. (19)
            force = sigma * float(mat.area(strain, prm))
        else:
            sigma = force = math.nan
        return EkfEstimate(
            strain=strain, strain_rate=math.nan, maxwell_strain=math.nan, load_tension=sigma,
            load_force=force, displacement=strain * prm.z0, charge=q, energy=energy,
            capacitance=c_p, voltage_p=q / c_p, covariance=np.empty((0, 0)), observable=True,
            held_samples=0, zeta=math.nan)
