"""
The tube bench's per-sample loops, compiled by numba (or run as Python), on plain floats.

:func:`advance_block`: exponential Euler ``x_{k+1} = x_k + Phi f(x_k, v_k)`` with the rates of
:func:`de_models.tube.net_stresses`; :func:`bench_block`: the block after the amplifier (mechanics,
C and dC/dt of tube Eq. 6-7, the port current). Same bits as the readable models: no ``fastmath``,
numpy's complex division, the C library's ``artanh``, the exponent 2 as data (``k[K_TWO]``). Cached
on disk. Details: docs/TUBE.md, "The tube bench's compiled loops".
"""

from __future__ import annotations

import math

from de_models import tube as tube_model
from de_models.compiled import cache_depends_on
from de_models.tube import net_stresses
from de_node_common.jit import njit
from de_node_common.jit import register_jitable

# The constants ``k`` of :func:`advance_block` (:func:`constants`): Phi row by row, the
# long-term and set moduli and the creep modulus (Pa), the rest stretches, the inverse
# viscosities (1 / (Pa s)) and creep time (1/s), and the exponent 2.0 (module docstring).
(K_P00, K_P01, K_P02, K_P10, K_P11, K_P12, K_P20, K_P21, K_P22, K_MU, K_MS, K_KC, K_R1, K_R2,
 K_I1, K_I2, K_IC, K_TWO) = range(18)


def constants(phi, equilibrium_modulus, set_modulus, creep_modulus, rest_axial, rest_hoop,
              axial_viscosity, hoop_viscosity, creep_time):
    """The ``k`` array of :func:`advance_block`, as ``TubeModel.advance`` forms its locals."""
    import numpy as np

    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = phi.tolist()
    return np.array([
        p00, p01, p02, p10, p11, p12, p20, p21, p22,
        equilibrium_modulus, set_modulus, creep_modulus, rest_axial, rest_hoop,
        1.0 / axial_viscosity, 1.0 / hoop_viscosity, 1.0 / creep_time, 2.0,
    ])


@register_jitable
def _rates(l1, l2, xi, w, s_ext, k):
    """dx/dt of the mechanics, [dl1/dt, dl2/dt, dxi/dt] in 1/s, as ``TubeModel.derivatives``.
    ``w``: eps v_p^2 / H0^2 of the sample, Pa; ``s_ext``: the axial stress of weight and load, Pa;
    ``k``: the constants (:func:`constants`)."""
    n1, n2, creep = net_stresses(l1, l2, xi, w, s_ext, k[K_MU], k[K_MS], k[K_KC], k[K_R1],
                                 k[K_R2], k[K_TWO])
    return n1 * k[K_I1], n2 * k[K_I2], creep * k[K_IC]


@register_jitable
def _step(l1, l2, xi, f0, f1, f2, k):
    """The state one sample on, x + Phi f (exponential Euler)."""
    return (l1 + (k[K_P00] * f0 + k[K_P01] * f1 + k[K_P02] * f2),
            l2 + (k[K_P10] * f0 + k[K_P11] * f1 + k[K_P12] * f2),
            xi + (k[K_P20] * f0 + k[K_P21] * f1 + k[K_P22] * f2))


@njit(cache=True)
def advance_block(w, k, s_ext, state, axial, hoop, axial_rate, hoop_rate):  # pragma: no cover
    """Advance the tube over one block; the state ``[l1, l2, xi]`` is updated in place.
    ``w``: eps v_p^2 / H0^2 per sample, Pa; ``s_ext``: axial nominal stress of weight and load, Pa;
    out: ``axial``, ``hoop`` (l1, l2 before each step, 1), ``axial_rate``, ``hoop_rate`` (1/s)."""
    l1, l2, xi = state[0], state[1], state[2]
    for j in range(len(w)):
        f0, f1, f2 = _rates(l1, l2, xi, w[j], s_ext, k)
        axial[j] = l1
        hoop[j] = l2
        axial_rate[j] = f0
        hoop_rate[j] = f1
        l1, l2, xi = _step(l1, l2, xi, f0, f1, f2, k)
    state[0] = l1
    state[1] = l2
    state[2] = xi


# The constants ``e`` of :func:`bench_block` (:func:`bench_constants`), on top of ``k``: the
# Maxwell factor eps / H0^2 (F/m^3), the DC divider R_l / (2 R_e + R_l) of tube Eq. (1), H0 and
# 2 R0 (m) and pi eps L0 (F) of tube Eq. (6)-(7), L0 (m) and the rest l1 of the displacement,
# 2 R_e (ohm), 1 / R_l (S), 2 R_e + R_l (ohm), omega_p = 2 pi f_p (rad/s), f_s (Hz).
(E_MAXWELL, E_DIVIDER, E_H0, E_TWO_R0, E_CAP_SCALE, E_L0, E_REST_AXIAL, E_SERIES,
 E_LEAKAGE_CONDUCTANCE, E_DC_RESISTANCE, E_OMEGA, E_SAMPLE_RATE) = range(12)


def bench_constants(model, port, probe_frequency, sample_rate):
    """The ``e`` array of :func:`bench_block` from a TubeModel and its TubePort."""
    import numpy as np

    return np.array([
        model._maxwell, port._divider, model.ref_thickness, 2.0 * model.ref_radius,
        model._capacitance_scale, model.ref_height, model.rest_axial, port._series,
        port._leakage_conductance, port._dc_resistance,
        2.0 * math.pi * probe_frequency, float(sample_rate),
    ])


@njit(cache=True)
def _reciprocal(re, im):  # pragma: no cover
    """1 / (re + j im) as numpy divides complex128 (Smith's method, numerator 1 + 0j)."""
    if abs(re) >= abs(im):
        rat = im / re
        scl = 1.0 / (re + im * rat)
        return (1.0 + 0.0 * rat) * scl, (0.0 - 1.0 * rat) * scl
    rat = re / im
    scl = 1.0 / (im + re * rat)
    return (1.0 * rat + 0.0) * scl, (0.0 * rat - 1.0) * scl


@njit(cache=True)
def bench_block(voltage, actuation, slope, probe, quadrature, limited, k, e, s_ext, state,
                last_actuation, mean_current, capacitance, displacement,
                current):  # pragma: no cover
    """The tube bench's block after the amplifier: mechanics, C and dC/dt, the port current.
    The arithmetic of ``TubeModel.advance``, ``TubePort.current`` and ``TubeHvaBench``'s ``mean``
    sampling in their operation order. Inputs: the amplifier's output split
    (:class:`de_hw_sim.hva.HvaOutput`), ``s_ext`` (Pa), ``last_actuation`` (V, previous block's
    last sample); ``state`` updated in place; out: ``capacitance`` (F), ``displacement`` (m),
    ``current`` (A, true)."""
    maxwell, divider = e[E_MAXWELL], e[E_DIVIDER]
    h0, two_r0, cap_scale = e[E_H0], e[E_TWO_R0], e[E_CAP_SCALE]
    l0, rest_axial = e[E_L0], e[E_REST_AXIAL]
    series, leakage, dc_resistance = e[E_SERIES], e[E_LEAKAGE_CONDUCTANCE], e[E_DC_RESISTANCE]
    omega, fs = e[E_OMEGA], e[E_SAMPLE_RATE]
    l1, l2, xi = state[0], state[1], state[2]
    previous = last_actuation
    for j in range(voltage.shape[0]):
        v_p = voltage[j] * divider
        w = maxwell * v_p * v_p
        f0, f1, f2 = _rates(l1, l2, xi, w, s_ext, k)  # mechanics (TubeModel.advance)
        # C and dC/dt at the sample (TubeModel._capacitance_and_rate), z (displacement)
        rho = h0 / (two_r0 * l1 * l2 * l2)
        artanh = math.atanh(rho)
        cap = cap_scale * l1 / artanh
        g = rho / ((1.0 - rho * rho) * artanh)
        rate = cap * ((1.0 + g) * f0 / l1 + 2.0 * g * f1 / l2)
        capacitance[j] = cap
        displacement[j] = l0 * (l1 - rest_axial)
        # the port (TubePort.current): Y = 1 / (2 R_e + 1 / (1 / R_l + j w C)); numpy's
        # complex sums add 0.0 to the parts that have no partner, which changes no bit here
        inner_re, inner_im = _reciprocal(leakage, omega * cap)
        y_re, y_im = _reciprocal(series + inner_re, inner_im)
        a = actuation[j]
        i_probe = y_re * probe[j] + y_im * quadrature[j]
        i_slow = a / dc_resistance + cap * slope[j]
        i = i_probe + i_slow + rate * (a + probe[j]) * divider
        if mean_current:
            step = 0.0 if limited[j] else a - previous
            i = i + cap * step * divider * fs
        current[j] = i
        previous = a
        l1, l2, xi = _step(l1, l2, xi, f0, f1, f2, k)
    state[0] = l1
    state[1] = l2
    state[2] = xi


# the machine code inlines the helpers of these modules (de_models.compiled)
cache_depends_on(advance_block, tube_model)
cache_depends_on(bench_block, tube_model)
