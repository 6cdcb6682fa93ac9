"""
The paper's sensor-based comparison estimator of the DE stack transducer (no ROS here).

Hoffstadt & Maas (2019), Section 5.2 (``papers/001_ecc4d4a109eb0710.txt``): the strain is
measured by the laser, the charge integrated from the current as in the EKF (stack Eq. 10),
the load from the static force balance (stack Eq. 19). Its estimate has the EKF's form
(:class:`de_self_sensing.ekf_filters.EkfEstimate`), so a node publishes either alike.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from de_models import stack as mat
from de_self_sensing.ekf_filters import EkfEstimate
from de_self_sensing.ekf_model import ChargeIntegrator
from de_self_sensing.ekf_model import EkfError
from de_models.stack import StackParameters


class SensorBasedEstimator:
    """
    The paper's sensor-based comparison: the strain comes from the laser sensor.

    The charge is integrated from the current exactly as in the EKF (stack Eq. 10); energy and
    capacitance use the measured strain, ``U = q^2 / (2 C_p(eps_laser))`` (stack Eq. 7, 11). The
    load comes from the static force balance stack Eq. (19), ``sigma_load = 2 U / V -
    sigma_elast(eps)``, which ignores inertia, viscosity and the Maxwell element (correct
    in steady state only), or is NaN with ``static_load=False``. Strain rate and Maxwell
    strain are NaN; the covariance is empty.

    :param params: stack parameters.
    :param sample_rate: sample rate of the current, Hz, > 0.
    :param initial_charge: charge at the first sample, C.
    :param static_load: estimate the load from stack Eq. (19) (True) or report NaN.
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
        """
        Integrate one block of current and combine it with the measured strain.

        :param current: measured terminal current, A, shape (n,).
        :param strain: laser-measured strain at the block's last sample, 1, < 1.
        :returns: the estimate at the block's last sample.
        """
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
