"""
The charge-state EKF's per-sample recursion in scalars and loops, compiled by numba (no ROS).

Stack Eq. (10), (12)-(18): :func:`run_block` is
:meth:`de_self_sensing.charge_state_ekf.ChargeStateEkf`'s predict / correct (its numpy reference,
within 1e-12) with Eq. (2), (3), (7), (11) and the Jacobians (16), (18) inlined; compiled where
numba is available (cached on disk), else the same Python.
"""

from __future__ import annotations

import math

from de_models import stack
from de_models import stack_sample
from de_models.compiled import cache_depends_on
from de_models.stack_sample import neo_hookean_slope
from de_models.stack_sample import neo_hookean_tension
from de_node_common.jit import njit
import numpy as np


@njit(cache=True, nogil=True)
def run_block(y, cur, x, p, carry, consts, qn):  # noqa: C901 - one recursion
    """Predict and correct once per sample, in place on ``x`` (5,), ``p`` (5, 5), ``carry``.
    ``y``: measured output v_DE,m - R_s i_DE,m of each sample, V (stack Eq. 12); ``cur``: measured
    current of each sample, A; ``x``: state (strain, strain rate, Maxwell strain, load tension,
    charge); ``p``: covariance; ``carry``: (current of the previous sample A, s since the last
    misfit, zeta used at the last sample, samples of the block without correction, 1 if the last
    was corrected); the first two are read and updated, the others written; ``consts``: (T, R,
    kappa, gamma_1, Y / 3, eta_E, E_1, E_1 / eta_1, 1 / (V C_p0), 1 / C_p0, a, b, (b sigma_i)^2,
    zeta_low, zeta_high, zeta switch charge, zeta_steady, settle, charge_zeta, q_p,min); ``qn``:
    Q_40 of stack Eq. (40) in the upper 4x4 of a 5x5 array."""
    t, r_meas, kap, g, y3, eta_e, e1, r = (consts[0], consts[1], consts[2], consts[3],
                                           consts[4], consts[5], consts[6], consts[7])
    inv_vc, inv_c0, a, b, q_charge = consts[8], consts[9], consts[10], consts[11], consts[12]
    z_low, z_high, z_switch, z_steady = consts[13], consts[14], consts[15], consts[16]
    settle, charge_zeta, q_min = consts[17], consts[18], consts[19]
    i_prev, since = carry[0], carry[1]
    held = 0.0
    corrected = 1.0
    zeta = z_low
    phi = np.zeros((5, 5))
    m = np.empty((5, 5))
    ph = np.empty(5)
    gain = np.empty(5)
    for k in range(len(y)):
        e, ed, ee, sl, q = x[0], x[1], x[2], x[3], x[4]
        if abs(q) <= z_switch:
            zeta = z_low
        else:
            zeta = max(z_steady, z_high * math.exp(-since / settle))
        s = 1.0 - e
        sk = s ** kap
        sigma_act = (q * q * sk * inv_vc - neo_hookean_tension(s, y3) - eta_e * ed
                     - e1 * ee)  # stack Eq. (2), (3), (11)
        d_el = kap * q * q * sk / s * inv_vc
        slope = neo_hookean_slope(s, y3)
        for i in range(5):
            for j in range(5):
                phi[i, j] = 1.0 if i == j else 0.0
        phi[0, 1] = t  # Phi = I + A T, stack Eq. (16), (17)
        phi[1, 0] = t * g / s * ((sigma_act - sl) / s - slope - d_el)
        phi[1, 1] = 1.0 - t * g * eta_e / s
        phi[1, 2] = -t * g * e1 / s
        phi[1, 3] = -t * g / s
        phi[1, 4] = t * g / s * 2.0 * q * sk * inv_vc
        phi[2, 1] = t
        phi[2, 2] = 1.0 - t * r
        phi[4, 4] = a
        # x_p = x + T f(x, q) (stack Eq. 13), q_p by stack Eq. (10)
        x[0] = e + t * ed
        x[1] = ed + t * (g * (sigma_act - sl) / s)
        x[2] = ee + t * (ed - r * ee)
        x[4] = a * q + b * i_prev
        # P_p = Phi P Phi^T + zeta Q (charge: (b sigma_i)^2)
        for i in range(5):
            for j in range(5):
                acc = 0.0
                for n in range(5):
                    acc += phi[i, n] * p[n, j]
                m[i, j] = acc
        for i in range(5):
            for j in range(5):
                acc = 0.0
                for n in range(5):
                    acc += m[i, n] * phi[j, n]
                p[i, j] = acc + zeta * qn[i, j]
        p[4, 4] += q_charge
        ik = cur[k]
        i_prev = ik
        since += t
        if abs(x[4]) < q_min:  # stack Eq. (15)
            held += 1.0
            corrected = 0.0
            continue
        corrected = 1.0
        s = 1.0 - x[0]
        sk = s ** kap
        q_mid = x[4] + 0.5 * b * ik
        h0 = -kap * sk / s * q_mid * inv_c0  # stack Eq. (18)
        h4 = sk * inv_c0
        for i in range(5):
            ph[i] = p[i, 0] * h0 + p[i, 4] * h4
        innovation_var = h0 * ph[0] + h4 * ph[4] + r_meas
        for i in range(5):
            gain[i] = ph[i] / innovation_var
        if zeta > charge_zeta:
            gain[4] = 0.0
        nu = y[k] - sk * q_mid * inv_c0
        for i in range(5):
            x[i] += gain[i] * nu
        # Joseph form: (I - K h) P (I - K h)^T + R K K^T
        for i in range(5):
            for j in range(5):
                m[i, j] = p[i, j] - gain[i] * (h0 * p[0, j] + h4 * p[4, j])
        for i in range(5):
            mh = h0 * m[i, 0] + h4 * m[i, 4]
            for j in range(5):
                p[i, j] = m[i, j] - mh * gain[j] + r_meas * gain[i] * gain[j]
    carry[0] = i_prev
    carry[1] = since
    carry[2] = zeta
    carry[3] = held
    carry[4] = corrected


# the machine code inlines the helpers of these modules (de_models.compiled)
cache_depends_on(run_block, stack, stack_sample)
