"""
The bidirectional flyback converter's energy packet in boundary-conduction mode (stack Eq. 5).

Hoffstadt & Maas (2019), Sections 2, 4.2: one packet moves ``Delta U_max = L_m I_m,max^2 / 2`` (J)
per period ``T_S = L_m I_m,max (1 / V_in + n / v_DE)`` (s); the average current ``i`` (A) follows
from ``v_DE i = Delta U_max / T_S``, ``v_DE = v_p + R_s i`` (stack Eq. 12).
:func:`converter_sample`: the packet loop over one sample, ``register_jitable`` (the bench kernel
and the readable converter call the same text). Derivation and the stall below ``v_stall = R_s
I_m,max / (2 n)``: docs/STACK.md, "The flyback converter".
"""

from __future__ import annotations

import math

from de_node_common import jit
from de_node_common.jit import register_jitable

# compiled into the caller's IR (numba's inline='always'): as a call, the loop's state passed in
# and out as a tuple costs the bench kernel a tenth of its per-sample time
inlined = register_jitable(inline='always') if jit.AVAILABLE else register_jitable


@register_jitable
def packet_energy(magnetizing_inductance, peak_current):
    """Delta U_max = L_m I_m,max^2 / 2, J (stack Eq. 5), of L_m (H) and I_m,max (A)."""
    return 0.5 * magnetizing_inductance * peak_current * peak_current


@register_jitable
def bcm_packet(voltage_p, peak_current, direction, series_resistance, input_voltage,
               turns_ratio, magnetizing_inductance):
    """(average current into the C_p node (A, signed), period T_S (s)) of one BCM packet. ``charge:
    (R_s / V_in) i^2 + (v_p / V_in + n) i - I_m,max / 2 = 0``, and for a discharge the same with
    ``-R_s / V_in`` and ``i = -x`` (the smaller positive root). At or below ``v_stall`` a discharge
    stalls: ``(-v_p / R_s, inf)``. ``voltage_p``: v_p, V (clamped at 0); ``peak_current``: I_m,max,
    A, > 0; ``direction``: +1 charge, -1 discharge; ``series_resistance``: R_s, ohm;
    ``input_voltage``: V_in, V; ``turns_ratio``: n, 1; ``magnetizing_inductance``: L_m, H."""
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


# The converter's parameters in ``fp`` from an offset ``f0`` (converter_sample), in the order of
# de_hw_sim.flyback.FlybackConfig's fields: L_m (H), V_in (V), n (1), U_max (J), v_max (V), the
# hysteresis band (V), the VOLTAGE-mode peak current, the largest peak current, the protection's
# band (V) and its peak current (A).
(F_MAGNETIZING_INDUCTANCE, F_INPUT_VOLTAGE, F_TURNS_RATIO, F_MAX_ENERGY, F_MAX_VOLTAGE,
 F_HYSTERESIS_BAND, F_VOLTAGE_MODE_PEAK_CURRENT, F_MAX_PEAK_CURRENT, F_PROTECTION_BAND,
 F_PROTECTION_PEAK_CURRENT) = range(10)
N_PARAMETERS = 10
_PHASE_DONE = 1.0 - 1e-9  # a packet counts as complete within this phase
_TRIP = 1.0 + 1e-9  # the protection trips beyond the cut-off charge times this


@inlined
def converter_sample(qc, c_p, dt, power_mode, power, v_set, peak_current, q_rated, r_s, fp, f0,
                     phase, direction, peak, hysteresis, protecting, packets, protection_events,
                     protection_energy, winding_energy, loss_energy,
                     capacitor_energy):  # noqa: C901 - one packet loop
    """The converter over one sample of ``dt`` (s) from the charge ``qc`` (C) on ``c_p`` (F).
    Packet by packet (a packet once started completes across the sample boundary), several whole
    packets in one chunk while nothing can change; POWER (``power_mode``: ``power`` +1 / 0 / -1) or
    the hysteresis voltage control to ``v_set`` (V, Section 5.4); charging stops at the cut-off and
    at the rated charge ``q_rated`` (C); beyond the cut-off the over-voltage protection discharges.
    ``peak_current``: I_m,max, A; ``r_s``: R_s, ohm. The packet state (``phase``, ``direction``,
    ``peak`` (A), ``hysteresis``, ``protecting``) and the counters (``packets``,
    ``protection_events``; energies in J) come in and go out: returns the charge after the sample
    and them, in the argument order."""
    band = fp[f0 + F_HYSTERESIS_BAND]
    inv_c = 1.0 / c_p
    q_limit = math.sqrt(2.0 * fp[f0 + F_MAX_ENERGY] * c_p)  # the cut-off as a charge, C
    q_volt = fp[f0 + F_MAX_VOLTAGE] * c_p
    if q_volt < q_limit:
        q_limit = q_volt
    q_trip = q_limit * _TRIP
    q_release = q_limit - fp[f0 + F_PROTECTION_BAND] * c_p
    if q_rated < q_limit:  # charging stops at the rated envelope if it is lower
        q_limit = q_rated
    q_set = v_set * c_p
    t = 0.0
    while t < dt:
        remaining = dt - t
        v_now = qc * inv_c
        if direction > 0 and qc >= q_limit:  # a charging packet at the cut-off: cut
            direction = 0
            phase = 0.0
        if direction == 0:
            if protecting and qc <= q_release:
                protecting = False
            elif not protecting and qc > q_trip:
                protecting = True
                protection_events += 1.0
            if protecting:
                d = -1
                peak = fp[f0 + F_PROTECTION_PEAK_CURRENT]
            else:
                if power_mode:
                    d = power
                else:  # Section 5.4, hysteresis voltage control
                    e = v_set - v_now
                    if hysteresis == 0:
                        if e > band:
                            hysteresis = 1
                        elif e < -band:
                            hysteresis = -1
                    elif (hysteresis > 0 and e <= 0.0) or (hysteresis < 0 and e >= 0.0):
                        hysteresis = 0
                    d = hysteresis
                if d == 0 or peak_current <= 0.0:
                    break
                if d > 0 and qc >= q_limit:
                    break
                if d < 0 and qc <= 0.0:
                    break
                peak = peak_current
            direction = d
            phase = 0.0
        d = direction
        i, period = bcm_packet(v_now, peak, d, r_s, fp[f0 + F_INPUT_VOLTAGE],
                               fp[f0 + F_TURNS_RATIO], fp[f0 + F_MAGNETIZING_INDUCTANCE])
        if math.isinf(period):  # stall: exponential through R_s over the rest
            q_end = qc * math.exp(-remaining * inv_c / r_s)
            du = 0.5 * (qc * qc - q_end * q_end) * inv_c
            capacitor_energy -= du
            loss_energy += du
            qc = q_end
            direction = 0
            break
        if phase > 0.0 or remaining < period:
            use = (1.0 - phase) * period
            if remaining < use:
                use = remaining
        else:
            k = math.floor(remaining / period)  # whole packets in one chunk
            if protecting:
                m = math.floor((q_release - qc) / (i * period))
                m = m if m > 1.0 else 1.0
                k = m if m < k else k
            elif not power_mode:
                m = math.floor((q_set - qc) / (i * period))
                m = m if m > 1.0 else 1.0
                k = m if m < k else k
            if d > 0:
                m = math.floor((q_limit - qc) / (i * period))
                m = m if m > 1.0 else 1.0
                k = m if m < k else k
            use = k * period
        abort = False
        if d > 0 and qc + i * use > q_limit:
            use = (q_limit - qc) / i
            abort = True
        elif d < 0 and qc + i * use < 0.0:
            use = qc / -i
            abort = True
        dq = i * use
        v_mid = (qc + 0.5 * dq) * inv_c
        capacitor_energy += v_mid * dq
        if protecting:
            protection_energy -= v_mid * dq
        loss_energy += r_s * i * i * use
        t += use
        qc += dq
        winding_energy += (d * packet_energy(fp[f0 + F_MAGNETIZING_INDUCTANCE], peak) * use
                           / period)
        phase_new = phase + use / period
        if abort:
            direction = 0
            phase = 0.0
        elif phase_new >= _PHASE_DONE:
            packets += float(int(phase_new + 1e-9))
            direction = 0
            phase = 0.0
        else:
            phase = phase_new
    return (qc, phase, direction, peak, hysteresis, protecting, packets, protection_events,
            protection_energy, winding_energy, loss_energy, capacitor_energy)
