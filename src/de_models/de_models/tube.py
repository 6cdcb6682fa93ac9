"""
The tubular actuator's mechanics (tube paper, Sec. II): the stress balance of its lumped model.

Paper: 000_5ecb031110125d4a.txt. State ``[l1, l2, xi]`` (axial and hoop stretch, the creep
branch's internal stretch, all 1); nominal stresses in Pa, tension positive. The model, its
readings of the paper and its parameters: docs/TUBE.md, "The tube model". Numba-compilable
(``register_jitable``): the bench kernel (:mod:`de_hw_sim.tube_kernel`) and the readable
:class:`de_hw_sim.tube.TubeModel` call this one text.
"""

from __future__ import annotations

from de_node_common.jit import register_jitable


@register_jitable
def net_stresses(l1, l2, xi, w, s_ext, mu, ms, kc, rest_axial, rest_hoop, two):
    """The net axial and hoop stresses that drive the dashpots, Pa, and the creep strain, 1.
    ``eta_1 dl1/dt = s_ext + p l2 - s_1``, ``eta_2 dl2/dt = p l1 - s_2``, ``tau_c dxi/dt = l1 -
    xi``, with ``p = w l1 l2`` the Maxwell stress relief, ``s_i = mu (l_i^2 - l3^2) / l_i + mu_set
    (b_i^2 - b3^2) / b_i...`` the long-term and set neo-Hookean networks (``l3^2 = 1 / (l1 l2)^2``,
    ``b_i`` the stretches from the rest state) and ``k_c (l1 - xi)`` the creep branch on the axial
    one.
    ``w``: eps v_p^2 / H0^2, Pa; ``s_ext``: (m g + F_load) / A0, Pa; ``mu``, ``ms``, ``kc``: mu_eq,
    mu_set, k_c, Pa; ``rest_axial``, ``rest_hoop``: the rest stretches; ``two``: 2.0, the exponent
    as data (a literal lets LLVM square by a multiply); returns (axial net stress, hoop net stress,
    l1 - xi)."""
    q = 1.0 / (l1 * l2) ** two  # l3^2
    b1 = l1 / rest_axial
    b2 = l2 / rest_hoop
    bq = 1.0 / (b1 * b2) ** two
    p = w * l1 * l2  # Maxwell stress eps E^2 l1 l2
    creep = l1 - xi
    s1 = (mu * (l1 * l1 - q) + ms * (b1 * b1 - bq)) / l1 + kc * creep
    s2 = (mu * (l2 * l2 - q) + ms * (b2 * b2 - bq)) / l2
    return s_ext + p * l2 - s1, p * l1 - s2, creep
