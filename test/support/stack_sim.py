"""The EKF tests' truth: the DE stack on a current source, RK4 at 20 kHz (stack Eqs. 3, 7, 10)."""

import numpy as np

from de_models import stack as mat
from de_models.stack import StackParameters

PRM = StackParameters()
FS = 20.0e3  # Hz
BLOCK = 20  # samples per block
Q_HOLD = 13e-6  # C: about 2.2 kV at the resulting strain


def simulate(current, load_force, *, noise=2.0, seed=0, x0=(0.0, 0.0, 0.0, 0.0)):
    """
    RK4, the current held per sample: the voltage measured (``noise`` V RMS), the current,
    and the true (eps, deps, eps_E1, q) at each sample.
    """
    g, y3, eta_e, e1 = PRM.gamma1, PRM.youngs_modulus / 3, PRM.eta_e, PRM.e1
    r, inv_vc, a0, tau, kap = PRM.e1 / PRM.eta1, 1 / (PRM.volume * PRM.c_p0), PRM.area0, \
        PRM.tau_p, PRM.kappa

    def f(x, i, fl):
        e, ed, ee, q = x
        s = 1 - e
        sact = q * q * s ** kap * inv_vc - y3 * (1 / s - s * s) - eta_e * ed - e1 * ee
        return np.array([ed, g * (sact - fl * s / a0) / s, ed - r * ee, i - q / tau])

    dt = 1 / FS
    out = np.empty((len(current), 4))
    x = np.array(x0, dtype=float)
    for k, (i, fl) in enumerate(zip(current, load_force)):
        out[k] = x
        k1 = f(x, i, fl)
        k2 = f(x + dt / 2 * k1, i, fl)
        k3 = f(x + dt / 2 * k2, i, fl)
        k4 = f(x + dt * k3, i, fl)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rng = np.random.default_rng(seed)
    current = np.asarray(current, dtype=float)
    v = out[:, 3] / mat.capacitance(out[:, 0], PRM) + PRM.r_s * current
    return v + noise * rng.standard_normal(v.size), current, out


def charge_then_hold(n, t_charge=5e-3):
    """A current of ``n`` samples: ``Q_HOLD`` in ``t_charge`` s, then the leakage q / tau_p."""
    t = np.arange(n) / FS
    return np.where(t < t_charge, Q_HOLD / t_charge, Q_HOLD / PRM.tau_p)
