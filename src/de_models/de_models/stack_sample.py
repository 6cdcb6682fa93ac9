"""
The DE stack over one sample, in scalars: the free stack's RK4 and the held stack's drive.

Stack Eq. 2-4, 6, 10, 13, 21 (free) and the drive of Fig. 5 (held), written once:
:mod:`de_hw_sim.stack_kernel` compiles them inline, :mod:`de_hw_sim.stack` runs them as Python,
same operation order, same bits. ``p``: the vector of :func:`coefficients` (``P_*``).
docs/STACK.md, "The stack model: equations and readings".
"""

from __future__ import annotations

import math

from de_node_common.jit import register_jitable

from de_models import stack

# The coefficient vector p: Y / 3 (Pa), eta_E (Pa s), E_1 (Pa), E_1 / eta_1 (1/s), gamma_1
# (m/kg), 1 / tau_p (1/s), kappa (1), c_el / (2 C_p0 V) (1/(F m^3)), 1 / A_0 (1/m^2).
(P_Y3, P_ETA_E, P_E1, P_E1_OVER_ETA1, P_GAMMA1, P_INV_TAU, P_KAPPA, P_EL_OVER_V,
 P_INV_AREA) = range(9)
N_COEFFICIENTS = 9

# stack Eq. (3) and its slope, compiled where a kernel calls them
neo_hookean_tension = register_jitable(stack.neo_hookean_tension)
neo_hookean_slope = register_jitable(stack.neo_hookean_slope)
strain_capacitance = register_jitable(stack.strain_capacitance)  # stack Eq. (7)


def coefficients(params: stack.StackParameters) -> list[float]:
    """The coefficient vector ``p`` (``P_*``) of ``params``."""
    return [params.youngs_modulus / 3.0, params.eta_e, params.e1, params.e1 / params.eta1,
            params.gamma1, 1.0 / params.tau_p, params.kappa,
            0.5 * params.electrostatic_factor / (params.c_p0 * params.volume),
            1.0 / params.area0]


@register_jitable
def actuation_tension(s, eps_dot, eps_1, q, p):
    """sigma_act = c_el q^2 (1 - eps)^kappa / (2 C_p0 V) - sigma_elast - eta_E eps_dot - E_1 eps_1,
    Pa (stack Eq. 2-4, 7, 11), of s = 1 - eps (1), eps_dot (1/s), eps_1 (1), q = q_p (C)."""
    return (p[P_EL_OVER_V] * q * q * s ** p[P_KAPPA] - neo_hookean_tension(s, p[P_Y3])
            - p[P_ETA_E] * eps_dot - p[P_E1] * eps_1)


@register_jitable
def free_rates(eps, eps_dot, eps_1, q, current, load_force, p):
    """(d eps, d eps_dot, d eps_1, d q_p) / dt of the free stack (stack Eq. 6, 10, 13, 21).
    ``current``: i_p into the C_p || R_p node, A; ``load_force``: N, tension positive."""
    s = 1.0 - eps
    sigma_act = actuation_tension(s, eps_dot, eps_1, q, p)
    sigma_load = load_force * s * p[P_INV_AREA]  # stack Eq. (21), Pa
    eps_ddot = p[P_GAMMA1] * (sigma_act - sigma_load) / s  # stack Eq. (6)/(13), 1/s^2
    eps_1_dot = eps_dot - p[P_E1_OVER_ETA1] * eps_1  # stack Eq. (6), row 3, 1/s
    return eps_dot, eps_ddot, eps_1_dot, current - q * p[P_INV_TAU]  # stack Eq. (10), A


@register_jitable
def free_sample(eps, eps_dot, eps_1, q, current, load_force, h, substeps, p):
    """The free stack after ``substeps`` classical RK4 steps of ``h`` (s), the inputs held."""
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        a0, a1, a2, a3 = free_rates(eps, eps_dot, eps_1, q, current, load_force, p)
        b0, b1, b2, b3 = free_rates(eps + hh * a0, eps_dot + hh * a1, eps_1 + hh * a2,
                                    q + hh * a3, current, load_force, p)
        c0, c1, c2, c3 = free_rates(eps + hh * b0, eps_dot + hh * b1, eps_1 + hh * b2,
                                    q + hh * b3, current, load_force, p)
        d0, d1, d2, d3 = free_rates(eps + h * c0, eps_dot + h * c1, eps_1 + h * c2,
                                    q + h * c3, current, load_force, p)
        eps, eps_dot, eps_1, q = (eps + h6 * (a0 + 2.0 * (b0 + c0) + d0),
                                  eps_dot + h6 * (a1 + 2.0 * (b1 + c1) + d1),
                                  eps_1 + h6 * (a2 + 2.0 * (b2 + c2) + d2),
                                  q + h6 * (a3 + 2.0 * (b3 + c3) + d3))
    return eps, eps_dot, eps_1, q


@register_jitable
def drive_response(e0, v0, omega, t):
    """The critically damped drive after ``t`` (s): (position error (1), rate (1/s)).
    ``e(t) = (e0 + (v0 + omega e0) t) exp(-omega t)``, ``e_dot(t) = (v0 - omega (v0 + omega e0) t)
    exp(-omega t)``, omega = 1 / tau_d (1/s)."""
    b = v0 + omega * e0
    decay = math.exp(-omega * t)
    return (e0 + b * t) * decay, (v0 - omega * b * t) * decay


@register_jitable
def held_sample(e, v, e1, q, current, h, substeps, omega, p):
    """The held stack after ``substeps`` steps of ``h`` (s): (eps - r, eps_dot, eps_1, q_p).
    ``e`` is the position error eps - r; the drive in closed form, ``eps_1`` (stack Eq. 6, row 3)
    and ``q_p`` (stack Eq. 10) by RK4 with the drive's rate at the stage times."""
    a = p[P_E1_OVER_ETA1]
    inv_tau = p[P_INV_TAU]
    for _ in range(substeps):
        v_mid = drive_response(e, v, omega, 0.5 * h)[1]
        e_end, v_end = drive_response(e, v, omega, h)
        k1 = v - a * e1
        k2 = v_mid - a * (e1 + 0.5 * h * k1)
        k3 = v_mid - a * (e1 + 0.5 * h * k2)
        k4 = v_end - a * (e1 + h * k3)
        e1 += h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4)
        g1 = current - q * inv_tau
        g2 = current - (q + 0.5 * h * g1) * inv_tau
        g3 = current - (q + 0.5 * h * g2) * inv_tau
        g4 = current - (q + h * g3) * inv_tau
        q += h / 6.0 * (g1 + 2.0 * (g2 + g3) + g4)
        e = e_end
        v = v_end
    return e, v, e1, q


@register_jitable
def held_load_force(eps, eps_dot, eps_1, q, reference, omega, area0, mass_z0, p):
    """The load cell's force on the held stack, N, tension positive (stack Eq. 2, 6, 21): ``A(eps)
    sigma_act - m_B z_0 eps_ddot`` with the drive's ``eps_ddot``."""
    s = 1.0 - eps
    sigma_act = actuation_tension(s, eps_dot, eps_1, q, p)
    return (sigma_act * area0 / s
            - mass_z0 * (omega * omega * (reference - eps) - 2.0 * omega * eps_dot))
