"""
The unrolled EKF recursion, one function that runs compiled by numba or as plain Python (no ROS).

Stack Eq. (13)-(18): :func:`run_block` is the per-sample predict/correct in scalars (sparse ``Phi``
and ``c^T``, Joseph form), run compiled inside :func:`step_block` or as ``run_block.py_func`` on
lists. No ``fastmath``: the two agree bit for bit, and with filterpy to 1e-12. Stack Eq. (3) is
:func:`de_models.stack.neo_hookean_tension`. Cached on disk.
"""

from __future__ import annotations

from de_models import stack
from de_models import stack_sample
from de_models.compiled import cache_depends_on
from de_models.stack_sample import neo_hookean_tension
from de_node_common.jit import njit
import numpy as np


@njit(cache=True, nogil=True)
def run_block(q_in, q, y, observable, zeta, x, p, consts, qn):  # noqa: C901 - one recursion
    """Predict and correct once per sample, in place on ``x`` (4,) and ``p`` (10,).
    Every argument is a 1-D array (compiled) or a list (``py_func``), indexed alike.
    ``q_in``: charge entering each prediction (the previous sample's), C; ``q``: charge at each
    sample, C; ``y``: measured output v_DE,m - R_s i_DE,m at each sample, V; ``observable``:
    whether each sample is corrected (stack Eq. 15); ``zeta``: Q scaling of each prediction; ``x``:
    state (strain, strain rate, Maxwell strain, load tension), updated; ``p``: upper triangle of P,
    row-major (00 01 02 03 11 12 13 22 23 33), updated; ``consts``: (T, R, kappa, gamma_1 T, Y / 3,
    eta_E, E_1, T r, 1 - T r, 1 / (V C_p0), 1 / C_p0), r = E_1 / eta_1; ``qn``: upper triangle of
    the process noise Q, row-major like ``p``."""
    t = consts[0]
    r_meas = consts[1]
    kap = consts[2]
    tgam = consts[3]
    y3 = consts[4]
    eta_e = consts[5]
    e1 = consts[6]
    tr = consts[7]
    m = consts[8]
    inv_vc = consts[9]
    inv_c0 = consts[10]
    q00 = qn[0]
    q01 = qn[1]
    q02 = qn[2]
    q03 = qn[3]
    q11 = qn[4]
    q12 = qn[5]
    q13 = qn[6]
    q22 = qn[7]
    q23 = qn[8]
    q33 = qn[9]
    e = x[0]
    ed = x[1]
    ee = x[2]
    sl = x[3]
    p00 = p[0]
    p01 = p[1]
    p02 = p[2]
    p03 = p[3]
    p11 = p[4]
    p12 = p[5]
    p13 = p[6]
    p22 = p[7]
    p23 = p[8]
    p33 = p[9]
    for k in range(len(q)):
        uk = q_in[k]
        z = zeta[k]
        # Prediction, stack Eq. (13) and (16)-(17), from the previous posterior.
        s = 1.0 - e
        inv_s = 1.0 / s
        el = uk * uk * s ** kap * inv_vc  # beta sigma_el, stack Eq. (11)
        sact = el - neo_hookean_tension(s, y3) - eta_e * ed - e1 * ee  # stack Eq. (2), (3)
        tg = tgam * inv_s
        dsig = sact - sl
        a = tg * (dsig * inv_s - y3 * (inv_s * inv_s + 2.0 * s) - kap * el * inv_s)
        b1 = 1.0 - tg * eta_e
        c = -tg * e1
        d = -tg
        e, ed, ee = e + t * ed, ed + tg * dsig, ee + t * ed - tr * ee
        # M = Phi P; Phi rows: (1 T 0 0), (a b1 c d), (0 T m 0), (0 0 0 1).
        m00 = p00 + t * p01
        m01 = p01 + t * p11
        m02 = p02 + t * p12
        m03 = p03 + t * p13
        m10 = a * p00 + b1 * p01 + c * p02 + d * p03
        m11 = a * p01 + b1 * p11 + c * p12 + d * p13
        m12 = a * p02 + b1 * p12 + c * p22 + d * p23
        m13 = a * p03 + b1 * p13 + c * p23 + d * p33
        m21 = t * p11 + m * p12
        m22 = t * p12 + m * p22
        m23 = t * p13 + m * p23
        # P_p = M Phi^T + zeta Q (upper triangle).
        p00 = m00 + t * m01 + z * q00
        p01 = a * m00 + b1 * m01 + c * m02 + d * m03 + z * q01
        p02 = t * m01 + m * m02 + z * q02
        p03 = m03 + z * q03
        p11 = a * m10 + b1 * m11 + c * m12 + d * m13 + z * q11
        p12 = t * m11 + m * m12 + z * q12
        p13 = m13 + z * q13
        p22 = t * m21 + m * m22 + z * q22
        p23 = m23 + z * q23
        p33 = p33 + z * q33
        if not observable[k]:
            continue
        # Correction, stack Eq. (13) and (18), at the predicted state.
        s = 1.0 - e
        sk = s ** kap * inv_c0 * q[k]
        h = -kap * sk / s
        innov = y[k] - sk
        ss = h * h * p00 + r_meas
        k0 = h * p00 / ss
        k1 = h * p01 / ss
        k2 = h * p02 / ss
        k3 = h * p03 / ss
        e += k0 * innov
        ed += k1 * innov
        ee += k2 * innov
        sl += k3 * innov
        # Joseph form with c^T = (h 0 0 0): P_ij - h K_i P_0j - h K_j P_0i + K_i K_j S.
        hk0 = h * k0
        hk1 = h * k1
        hk2 = h * k2
        hk3 = h * k3
        n00 = p00 - 2.0 * hk0 * p00 + k0 * k0 * ss
        n01 = p01 - hk0 * p01 - hk1 * p00 + k0 * k1 * ss
        n02 = p02 - hk0 * p02 - hk2 * p00 + k0 * k2 * ss
        n03 = p03 - hk0 * p03 - hk3 * p00 + k0 * k3 * ss
        p11 = p11 - 2.0 * hk1 * p01 + k1 * k1 * ss
        p12 = p12 - hk1 * p02 - hk2 * p01 + k1 * k2 * ss
        p13 = p13 - hk1 * p03 - hk3 * p01 + k1 * k3 * ss
        p22 = p22 - 2.0 * hk2 * p02 + k2 * k2 * ss
        p23 = p23 - hk2 * p03 - hk3 * p02 + k2 * k3 * ss
        p33 = p33 - 2.0 * hk3 * p03 + k3 * k3 * ss
        p00 = n00
        p01 = n01
        p02 = n02
        p03 = n03
    x[0] = e
    x[1] = ed
    x[2] = ee
    x[3] = sl
    p[0] = p00
    p[1] = p01
    p[2] = p02
    p[3] = p03
    p[4] = p11
    p[5] = p12
    p[6] = p13
    p[7] = p22
    p[8] = p23
    p[9] = p33


# The workspace ``w`` of :func:`step_block` (float64): the filter's state between calls and
# the block's results.
W_X = 0  # w[0:4]: state x (strain, strain rate, Maxwell strain, load tension)
W_P = 4  # w[4:14]: upper triangle of P, row-major (see run_block)
W_CHARGE = 14  # the integrator's charge before the next current sample acts, C
W_Q_PREV = 15  # the charge entering the next prediction (the last sample's q), C
W_OBSERVABLE = 16  # 1 if the block's last sample was corrected, else 0
W_HELD = 17  # samples of the block without correction
W_ZETA = 18  # the Q scaling of the block's last prediction
W_FINITE = 19  # 1 if every sample was finite (the block was run), else 0
W_SIZE = 20
# The constants ``c`` of :func:`step_block` (float64): run_block's consts and qn, then the
# settings of the charge integration, the Q scaling, the observability and the output.
C_CONSTS = 0  # c[0:11]: consts of run_block
C_QN = 11  # c[11:21]: qn of run_block
C_A = 21  # a = exp(-T / tau_p), stack Eq. (10)
C_B = 22  # b = tau_p (1 - a), s, stack Eq. (10)
C_ZETA_SWITCH = 23  # zeta_switch_charge, C
C_ZETA_HIGH = 24
C_ZETA_LOW = 25
C_MIN_CHARGE = 26  # q_p,min, C, stack Eq. (15)
C_R_S = 27  # R_s, ohm, stack Eq. (12)
C_SIZE = 28


def warm_up() -> None:
    """Compile (or load from the on-disk cache) before the first real block."""
    w = np.zeros(W_SIZE)
    w[W_P:W_P + 10] = np.eye(4)[np.triu_indices(4)]
    c = np.full(C_SIZE, 0.5)
    c[C_QN:C_QN + 10] = np.eye(4)[np.triu_indices(4)] * 1e-12
    step_block(np.full(1, 100.0), np.full(1, 1e-6), w, c)


@njit(cache=True, nogil=True)
def step_block(v, i, w, c):
    """One block of the filters' ``step_block`` (:mod:`de_self_sensing.ekf_filters`) in one call.
    The charge integration of stack Eq. (10) (``q[k+1] = a q[k] + b i[k]``, as
    :class:`de_self_sensing.ekf_model.ChargeIntegrator`), the output y = v - R_s i of stack Eq.
    (12), the observability of stack Eq. (15) and the Q scaling per sample, then :func:`run_block`
    on the state in ``w``. Four arguments: the call's cost is paid per argument.
    ``v``: measured terminal voltage, V, (n,); ``i``: measured terminal current, A, (n,); ``w``:
    workspace (``W_*``): state, covariance, charge and the charge entering the first prediction,
    updated to the block's end; the block's results written. A block with a non-finite sample
    changes nothing but ``w[W_FINITE] = 0``; ``c``: constants (``C_*``)."""
    n = v.shape[0]
    for k in range(n):
        if not (np.isfinite(v[k]) and np.isfinite(i[k])):
            w[W_FINITE] = 0.0
            return
    w[W_FINITE] = 1.0
    a = c[C_A]
    b = c[C_B]
    q = np.empty(n)
    q_in = np.empty(n)
    zeta = np.empty(n)
    y = np.empty(n)
    observable = np.empty(n, dtype=np.bool_)
    held = 0
    acc = w[W_CHARGE]
    for k in range(n):
        q[k] = acc
        acc = b * i[k] + a * acc
    for k in range(n):
        q_in[k] = w[W_Q_PREV] if k == 0 else q[k - 1]
        zeta[k] = c[C_ZETA_HIGH] if abs(q_in[k]) > c[C_ZETA_SWITCH] else c[C_ZETA_LOW]
        y[k] = v[k] - c[C_R_S] * i[k]
        observable[k] = abs(q[k]) >= c[C_MIN_CHARGE]
        if not observable[k]:
            held += 1
    run_block(q_in, q, y, observable, zeta, w[W_X:W_X + 4], w[W_P:W_P + 10],
              c[C_CONSTS:C_CONSTS + 11], c[C_QN:C_QN + 10])
    w[W_CHARGE] = acc
    w[W_Q_PREV] = q[n - 1]
    w[W_OBSERVABLE] = 1.0 if observable[n - 1] else 0.0
    w[W_HELD] = held
    w[W_ZETA] = zeta[n - 1]


# the machine code inlines the helpers of these modules (de_models.compiled)
cache_depends_on(run_block, stack, stack_sample)
cache_depends_on(step_block, stack, stack_sample)
