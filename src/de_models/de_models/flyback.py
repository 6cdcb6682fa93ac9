"""
The bidirectional flyback converter's energy packet in boundary-conduction mode (stack Eq. 5).

Hoffstadt & Maas (2019), stack Eq. (5) and Sections 2, 4.2: one packet moves ``Delta U_max =
L_m I_m,max^2 / 2`` (J) per switching period ``T_S = L_m I_m,max (1 / V_in + n / v_DE)`` (s),
and the winding's average current ``i`` (A) follows from ``v_DE i = Delta U_max / T_S`` with
``v_DE = v_p + R_s i`` (stack Eq. 12). Numba-compilable (``register_jitable``): the bench
kernel and the readable converter call the same text. The derivation, the stall below
``v_stall = R_s I_m,max / (2 n)`` and the identified parameters: docs/STACK.md, "The flyback
converter".
"""

from __future__ import annotations

import math

from de_node_common.jit import register_jitable


@register_jitable
def packet_energy(magnetizing_inductance, peak_current):
    """Delta U_max = L_m I_m,max^2 / 2, J (stack Eq. 5), of L_m (H) and I_m,max (A)."""
    return 0.5 * magnetizing_inductance * peak_current * peak_current


@register_jitable
def bcm_packet(voltage_p, peak_current, direction, series_resistance, input_voltage,
               turns_ratio, magnetizing_inductance):
    """(average current into the C_p node (A, signed), period T_S (s)) of one BCM packet.
    ``charge: (R_s / V_in) i^2 + (v_p / V_in + n) i - I_m,max / 2 = 0``, and for a discharge the
    same with ``-R_s / V_in`` and ``i = -x`` (the smaller positive root). At or below ``v_stall`` a
    discharge stalls: ``(-v_p / R_s, inf)``.
    ``voltage_p``: v_p, V (clamped at 0); ``peak_current``: I_m,max, A, > 0; ``direction``: +1
    charge, -1 discharge; ``series_resistance``: R_s, ohm; ``input_voltage``: V_in, V;
    ``turns_ratio``: n, 1; ``magnetizing_inductance``: L_m, H."""
    v = voltage_p if voltage_p > 0.0 else 0.0
    r = series_resistance
    a = r / input_voltage
    b = v / input_voltage + turns_ratio
    c = 0.5 * peak_current
    du = packet_energy(magnetizing_inductance, peak_current)  # stack Eq. (5), J
    if direction > 0:
        i = 2.0 * c / (b + math.sqrt(b * b + 4.0 * a * c))
        return i, du / ((v + r * i) * i)
    if turns_ratio * v <= c * r:  # v_p <= v_stall: the ramp cannot reach I_m,max
        return -v / r, math.inf
    x = 2.0 * c / (b + math.sqrt(b * b - 4.0 * a * c))
    return -x, du / ((v - r * x) * x)
