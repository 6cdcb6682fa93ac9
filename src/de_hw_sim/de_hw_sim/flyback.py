"""
Bidirectional flyback converter feeding a DE transducer: energy packets at sub-sample resolution.

Source: 001_ecc4d4a109eb0710.txt (Hoffstadt & Maas 2019), stack Eq. (5) and Sections 2, 4.2,
5.3-5.4. The converter moves one energy packet per switching period ``T_S``::

    p = +Delta U_max / T_S (charge), 0 (off), -Delta U_max / T_S (discharge)   # stack Eq. (5)
    Delta U_max = L_m I_m,max^2 / 2                                           # stack Eq. (5)

stack Eq. (5) as extracted prints ``L_m I_m,max / 2``; the physical law (energy in the magnetising
inductance at peak current) has the square and is used here. The capacitance receives
``p' = p - p_Re`` (Section 2), the electrode loss ``p_Re = R_s i^2`` taken with the average
current ``i``, as the paper's power balance does.

Switching period: boundary-conduction mode (BCM). The paper gives neither ``L_m`` nor ``T_S``.
In BCM every period lasts as long as the magnetising current takes to rise to ``I_m,max`` on
the primary (input voltage ``V_in``) and to fall back to zero on the secondary (turns ratio
``n``, winding voltage ``v_DE``)::

    T_S = L_m I_m,max (1 / V_in + n / v_DE)

so ``T_S`` grows with ``I_m,max`` and with ``1 / v_DE``, and the packet power
``Delta U_max / T_S = (I_m,max / 2) / (1 / V_in + n / v_DE)`` is proportional to ``I_m,max``.
That is the behaviour the paper reports: halving ``I_m,max`` from 8 A to 4 A halves the
bandwidth (Fig. 9: 400 Hz -> 200 Hz) and the steady-state spread (Fig. 8: 0.05 -> 0.03 mJ);
a fixed ``T_S`` (power ~ ``I_m,max^2``) would quarter the power and put the 4 A bandwidth
near 100 Hz. BCM is therefore modelled.

The average winding current over a period follows from ``v_DE i = Delta U_max / T_S`` with
``v_DE = v_p + R_s i`` (stack Eq. 12)::

    charge:     (R_s / V_in) i^2 + (v_p / V_in + n) i - I_m,max / 2 = 0,   i > 0
    discharge: -(R_s / V_in) x^2 + (v_p / V_in + n) x - I_m,max / 2 = 0,   i = -x < 0

(smaller positive root). A discharge needs a positive winding voltage ``v_p - R_s x``: below
``v_stall = R_s I_m,max / (2 n)`` (270 V at 8 A with the defaults) the magnetising current
cannot reach ``I_m,max``; the converter then stays on with the current limited by ``R_s``
(``i = -v_p / R_s``, winding voltage zero, the energy lost in ``R_s``, integrated exactly as
an exponential with ``R_s C_p = 0.81 ms``) and completes no packet.
The paper never discharges that far (its steps stay at 1.5-2.5 kV); this keeps the model
defined down to 0 V.

Parameter choice (effective values identified from the paper's observed dynamics, not a
converter design; all in :class:`FlybackConfig`). In BCM the packet power ``(I_m,max / 2) /
(1 / V_in + n / v_DE)`` does not depend on ``L_m``, and ``L_m`` alone sets the packet energy
``Delta U_max``, so the two are identified from two different observations of the paper:

- ``L_m = 6 uH`` from the hysteresis: ``Delta U_max = 192 uJ`` at 8 A and 48 uJ at 4 A. With
  Table 1's ``delta_S = 4 Delta U_max`` this gives an energy threshold of 0.19 mJ at 4 A,
  16 V at 2 kV and 6 nF, the "v_p ~ 16 V" threshold the paper quotes in Section 5.4.
- ``n`` from the bandwidth, at ``V_in = 24 V`` (``V_in`` cannot be told apart from ``n``: it
  enters the power only as ``1 / V_in`` beside ``n / v_DE``, 4 % of it at 2 kV and n = 2000).
  Fig. 9's -3 dB points (Section 5.3: about 200 / 400 / 400 Hz for the sensor-based 2PC 4 A /
  2PC 8 A / 3PC) are set by the power, so ``n`` is fitted to them: ``de_identify converter``
  runs the three sensor-based ``stack_fig9`` scenarios on the ROS-free replica of the loop
  (:mod:`de_bringup.replica.stack_loop`, the graph's series to the last bit) and minimises the
  squared log ratios to the paper's cut-offs, which gives n = 2490 (217 / 433 / 346 Hz:
  +8 / +8 / -13 %; docs/STACK.md, "The converter identified from Fig. 9"), the default since
  2026-12-22 (before: ``n = 2000``, a choice by hand, 270 / 535 / 440 Hz).
  The converter is secondary limited: with ``R_s = 135 kOhm`` it must stay at a few mA on
  the secondary (2 mA already drops 270 V across ``R_s``), so the charging current is about
  ``I_m,max / (2 n)``. At n = 2000 / 2490 and 8 A near 2 kV: 1.9 / 1.55 mA, i.e. 3.8 / 3.1 W
  into ``C_p`` (4.3 / 3.4 W from the winding, the rest lost in ``R_s``; at n = 2000 2.9 W at
  1.5 kV and 4.7 W at 2.5 kV), half of it at 4 A; ``T_S`` = 45 / 56 us at 8 A and 24 / 29 us
  at 4 A (1-2 packets per 50 us sample). 0 -> 12 mJ takes 6.2 / 7.6 ms at 8 A and
  12.3 / 15.2 ms at 4 A, 6.75 -> 18.75 mJ 3.1 / 3.9 ms at 8 A ("within a few ms").

Sub-sample resolution: the converter is simulated packet by packet inside each sample
(several whole packets in one chunk when nothing can change in between). A packet once started
is completed, across the sample boundary if need be, as a BCM cycle is; the voltage control
decides at packet boundaries, as the converter's own (FPGA) control does. The current is
reported as the sample average (what an anti-aliased ADC behind the 1 kOhm shunt sees, Section
5.1), so a 20 kHz sample stream shows the discrete switching of the controller and of the
packets (1-3 per sample), not the individual current pulses.

Command modes (``bench_model.Command``):

- POWER: ``power`` +1 / 0 / -1 with ``peak_current`` ``I_m,max`` (stack Eq. 5, 35, 39).
- VOLTAGE: the converter's own hysteresis voltage control (Section 5.4, Hoffstadt and Maas
  2016): when ``|v* - v_p| > Delta v = 30 V`` the converter charges or discharges until the
  voltage reaches ``v*``, then idles. The voltage is sensed between packets, when the secondary
  current is zero and ``v_DE = v_p``. Peak current: the command's ``peak_current`` if > 0, else
  ``FlybackConfig.voltage_mode_peak_current`` (8 A, the paper's maximum; its value for Fig. 10
  is not given).

Cut-off (Fig. 4, ``U_c,diel,max``): charging stops whenever ``U = q_p^2 / (2 C_p)`` would
exceed ``max_energy`` (27 mJ = 3 kV at 6 nF; the paper's converter is rated 2.5 kV, Section 5.1,
so 3 kV sits above every operating point and below breakdown) or ``v_p`` would exceed
``max_voltage`` (3 kV; it binds where ``C_p < C_p0``, a stack stretched by a tensile load),
whatever the command; a charging packet in progress is cut short, so the cut-off holds at
sample resolution. Charging also stops at the rated envelope (below).

Rated envelope: the cut-off alone only stops charging at the present ``C_p``. A
stack compressed by a load (``C_p > C_p0``) and charged to the cut-off holds far more charge
than the rating allows on ``C_p0``; released, it relaxes at constant charge (``C_p`` falls,
``v_p = q_p / C_p`` and ``U = q_p^2 / (2 C_p)`` rise) and the protection below cannot keep up
(-160 N released at once from a 2.5 kV setpoint peaked at 46.5 mJ / 3.48 kV). So the converter
never charges beyond the charge at which the released, uncompressed stack holds the rating::

    q_safe = min(sqrt(2 max_energy C_p0), max_voltage C_p0)     (18 uC at 6 nF, 27 mJ, 3 kV)

(``C_p0``: the stack's capacitance at zero strain, ``FlybackConverter(rest_capacitance=)``). At
release the Maxwell pressure still compresses the stack (``C_p >= C_p0`` at zero load), so the
released energy ``q_p^2 / (2 C_p)`` stays at or below ``max_energy`` and ``v_p`` at or below
``max_voltage``. Charging stops at ``min(cut-off charge, q_safe)``: under compression, and
already under the Maxwell pressure of a free stack at zero load (25.4 mJ at q_safe), the rated
energy is out of reach; that is the point. The protection below keeps its cut-off.

Over-voltage protection (issue 11): when ``C_p`` falls at constant charge below what the
charge was limited for (a tensile load rising, ``C_p < C_p0``), or the state is set beyond
the cut-off, the energy or voltage can pass the cut-off with the converter idle. At every
packet boundary (and at every sample while idle) the converter therefore compares the state
it senses (``q_p`` and ``C_p`` of the sample) with the cut-off; beyond it (by more than
1e-9 relative, so a packet cut exactly at the cut-off does not trip it) it runs discharge
packets at ``protection_peak_current``, whatever the command, until ``v_p`` is
``protection_band`` below the cut-off voltage ``min(max_voltage, sqrt(2 max_energy / C_p))``
(30 V: 2 % of the energy at 3 kV, about two 10 A packets), and then takes the command again;
a charging packet in progress when the cut-off has fallen below ``q_p`` is cut at once. The
energy goes back to the source, as every discharge packet's does. Each trip counts once in
``protection_events``; ``protection_energy`` sums what the protection took out of ``C_p`` (J).

The protection acts on the measured state and cannot anticipate. At 10 A it takes about 7 W
out of ``C_p`` at 3 kV (2.4 mA); a faster change still overshoots the cut-off until the
protection catches up: a tensile load stepped from 10 to 40 N at the cut-off voltage peaks at
3.68 kV and is back within 5 ms. Before the rated envelope a step release of -50 N from the
cut-off peaked at 34 mJ / 3.1 kV (42 mJ / 3.56 kV without the protection); with it, 25.1 mJ /
2.79 kV and no trip (``test_overvoltage_protection.py``). Below the cut-off nothing changes.
"""

from __future__ import annotations

import dataclasses
import math

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.checks import require_positive
from de_hw_sim.checks import require_positive_fields

_PHASE_DONE = 1.0 - 1e-9  # a packet counts as complete within this phase
_TRIP = 1.0 + 1e-9  # the protection trips beyond the cut-off charge times this


class FlybackError(BenchModelError):
    """The flyback converter was configured or driven with a value it cannot take."""


@dataclasses.dataclass(frozen=True)
class FlybackConfig:
    """
    Parameters of the bidirectional flyback converter (effective BCM values, see module doc).

    :param magnetizing_inductance: L_m, primary side, H (stack Eq. 5).
    :param input_voltage: primary (low-voltage side) supply V_in, V.
    :param turns_ratio: n = N_s / N_p, 1.
    :param max_energy: cut-off U_c,diel,max, J (Fig. 4); default 1/2 6 nF (3 kV)^2.
    :param max_voltage: cut-off voltage across C_p, V (3 kV: U_c,diel,max at C_p0 = 6 nF).
    :param protection_band: the over-voltage protection discharges until v_p is this far
        below the cut-off voltage, V.
    :param protection_peak_current: I_m,max of the protection's discharge packets, A (the
        converter's largest, ``max_peak_current``, by default).
    :param hysteresis_band: voltage-mode threshold Delta v, V (Section 5.4).
    :param voltage_mode_peak_current: I_m,max in VOLTAGE mode when the command gives 0, A.
    :param max_peak_current: largest accepted I_m,max, A.
    """

    magnetizing_inductance: float = 6.0e-6
    input_voltage: float = 24.0
    turns_ratio: float = 2490.0
    max_energy: float = 0.5 * 6.0e-9 * 3000.0 ** 2
    max_voltage: float = 3000.0
    hysteresis_band: float = 30.0
    voltage_mode_peak_current: float = 8.0
    max_peak_current: float = 10.0
    protection_band: float = 30.0
    protection_peak_current: float = 10.0

    def __post_init__(self) -> None:
        require_positive_fields(self, error=FlybackError)
        if self.voltage_mode_peak_current > self.max_peak_current:
            msg = (f'FlybackConfig.voltage_mode_peak_current ({self.voltage_mode_peak_current} A)'
                   f' must not exceed max_peak_current ({self.max_peak_current} A)')
            raise FlybackError(msg)
        if self.protection_peak_current > self.max_peak_current:
            msg = (f'FlybackConfig.protection_peak_current ({self.protection_peak_current} A)'
                   f' must not exceed max_peak_current ({self.max_peak_current} A)')
            raise FlybackError(msg)

    def cut_off_charge(self, capacitance: float) -> float:
        """The cut-off as a charge on ``capacitance``: min(sqrt(2 U_max C), v_max C), C."""
        return min(math.sqrt(2.0 * self.max_energy * capacitance),
                   self.max_voltage * capacitance)

    def rated_charge(self, rest_capacitance: float) -> float:
        """
        The rated envelope as a charge: min(sqrt(2 U_max C_p0), v_max C_p0), C (module doc).

        :param rest_capacitance: C_p0, the stack's capacitance at zero strain, F.
        """
        return min(math.sqrt(2.0 * self.max_energy * rest_capacitance),
                   self.max_voltage * rest_capacitance)

    def packet_energy(self, peak_current: float) -> float:
        """Delta U_max = L_m I_m,max^2 / 2, J (stack Eq. 5)."""
        return 0.5 * self.magnetizing_inductance * peak_current * peak_current


def packet(
    voltage_p: float, peak_current: float, direction: int, config: FlybackConfig,
    series_resistance: float,
) -> tuple[float, float]:
    """
    Average current and period of one BCM packet at the capacitor voltage ``voltage_p``.

    :param voltage_p: v_p, V (clamped at 0).
    :param peak_current: I_m,max, A, > 0.
    :param direction: +1 charge, -1 discharge.
    :param config: converter parameters.
    :param series_resistance: R_s, ohm.
    :returns: (i, T_S): average current into the C_p node over the period, A (signed), and
        T_S, s (``math.inf`` in the discharge stall regime, see module doc).
    """
    v = voltage_p if voltage_p > 0.0 else 0.0
    r = series_resistance
    a = r / config.input_voltage
    b = v / config.input_voltage + config.turns_ratio
    c = 0.5 * peak_current
    du = config.packet_energy(peak_current)  # stack Eq. (5), J
    if direction > 0:
        i = 2.0 * c / (b + math.sqrt(b * b + 4.0 * a * c))
        return i, du / ((v + r * i) * i)
    if config.turns_ratio * v <= c * r:  # v_p <= v_stall: the ramp cannot reach I_m,max
        return -v / r, math.inf
    x = 2.0 * c / (b + math.sqrt(b * b - 4.0 * a * c))
    return -x, du / ((v - r * x) * x)


class FlybackConverter:
    """
    The converter with its packet state, the voltage-mode hysteresis and energy counters.

    Counters (since construction or :meth:`reset`): ``packets`` completed, ``winding_energy``
    (J, delivered by the winding to the terminal, negative when discharging),
    ``loss_energy`` (J, dissipated in R_s), ``capacitor_energy`` (J, delivered into C_p,
    i.e. integral of v_p i dt, before leakage); ``protection_events`` (over-voltage
    protection trips, module doc) and ``protection_energy`` (J taken out of C_p by them).

    :param config: converter parameters.
    :param series_resistance: the transducer's R_s, ohm (Table 1: 135 kOhm).
    :param rest_capacitance: the transducer's C_p0, F (Table 1: 6 nF): the rated envelope
        (module doc) is ``config.rated_charge(rest_capacitance)``.
    """

    def __init__(self, config: FlybackConfig, series_resistance: float,
                 rest_capacitance: float) -> None:
        require_positive('FlybackConverter', 'series_resistance', series_resistance, 'ohm',
                         error=FlybackError)
        require_positive('FlybackConverter', 'rest_capacitance', rest_capacitance, 'F',
                         error=FlybackError)
        self.config = config
        self.series_resistance = float(series_resistance)
        self.rest_capacitance = float(rest_capacitance)
        #: the rated envelope, C: the converter never charges beyond it (module doc)
        self.rated_charge = config.rated_charge(self.rest_capacitance)
        self.reset()

    def reset(self) -> None:
        """Idle, no packet in progress, hysteresis off, counters zero."""
        self._phase = 0.0  # fraction of the packet in progress, 0 = at a packet boundary
        self._direction = 0  # sign of the packet in progress
        self._peak = 0.0  # I_m,max of the packet in progress, A
        self._hysteresis = 0  # voltage-mode state: +1 charging, -1 discharging, 0 idle
        self._protecting = False  # over-voltage protection discharging
        self.packets = 0
        self.protection_events = 0
        self.protection_energy = 0.0
        self.winding_energy = 0.0
        self.loss_energy = 0.0
        self.capacitor_energy = 0.0

    @property
    def busy(self) -> bool:
        """True while a packet is in progress (it completes before the converter idles)."""
        return self._direction != 0

    @property
    def protecting(self) -> bool:
        """True while the over-voltage protection discharges C_p (module doc)."""
        return self._protecting

    def average_power(self, voltage_p: float, peak_current: float, direction: int) -> float:
        """
        Power p' into C_p when running continuously at ``voltage_p``, W (stack Eq. 5 less p_Re).

        :param voltage_p: v_p, V.
        :param peak_current: I_m,max, A.
        :param direction: +1 charge, -1 discharge.
        """
        i, _ = packet(voltage_p, peak_current, direction, self.config, self.series_resistance)
        return voltage_p * i

    def _decide(self, mode: int, power: int, v_set: float, v_now: float) -> int:
        """Direction for the next packet (at a packet boundary)."""
        if mode == MODE_POWER:
            return power
        e = v_set - v_now  # Section 5.4, hysteresis voltage control
        h = self._hysteresis
        band = self.config.hysteresis_band
        if h == 0:
            if e > band:
                h = 1
            elif e < -band:
                h = -1
        elif (h > 0 and e <= 0.0) or (h < 0 and e >= 0.0):
            h = 0
        self._hysteresis = h
        return h

    def sample(
        self, dt: float, charge: float, capacitance: float, mode: int, power: int,
        voltage: float, peak_current: float,
    ) -> float:
        """
        Run the converter over one sample of length ``dt`` and return the charge it moves.

        ``C_p`` is taken as constant over the sample (the strain moves little in 50 us); the
        leakage through R_p is the stack model's business. Beyond the cut-off the over-voltage
        protection discharges, whatever the command (module doc).

        :param dt: sample period, s.
        :param charge: q_p at the start of the sample, C.
        :param capacitance: C_p over the sample, F.
        :param mode: ``MODE_POWER`` or ``MODE_VOLTAGE``.
        :param power: +1 / 0 / -1 (mode POWER).
        :param voltage: commanded v*, V (mode VOLTAGE).
        :param peak_current: I_m,max, A (0 in VOLTAGE mode: the configured default).
        :returns: charge moved into the C_p node during the sample, C (sample-average current
            times ``dt``).
        """
        cfg = self.config
        if mode == MODE_VOLTAGE:
            if peak_current <= 0.0:
                peak_current = cfg.voltage_mode_peak_current
        elif mode != MODE_POWER:
            msg = f'mode must be {MODE_VOLTAGE} (VOLTAGE) or {MODE_POWER} (POWER), got {mode}'
            raise FlybackError(msg)
        if peak_current > cfg.max_peak_current:
            msg = (f'peak_current {peak_current} A exceeds FlybackConfig.max_peak_current '
                   f'{cfg.max_peak_current} A')
            raise FlybackError(msg)
        r = self.series_resistance
        inv_c = 1.0 / capacitance
        q_cut = cfg.cut_off_charge(capacitance)  # cut-off, C
        q_trip = q_cut * _TRIP  # over-voltage protection trips beyond this charge
        q_release = q_cut - cfg.protection_band * capacitance  # ... and releases here
        # charging stops at the cut-off or at the rated envelope, whichever is lower
        q_limit = min(q_cut, self.rated_charge)
        q_set = voltage * capacitance  # voltage-mode target, C
        q = charge
        t = 0.0
        while t < dt:
            remaining = dt - t
            v_now = q * inv_c
            if self._direction > 0 and q >= q_limit:
                # A charging packet in progress at or past the charge limit (C_p fell since it
                # began): cut it here; beyond the cut-off the protection takes over below.
                self._direction = 0
                self._phase = 0.0
            if self._direction == 0:
                if self._protecting and q <= q_release:
                    self._protecting = False
                elif not self._protecting and q > q_trip:
                    self._protecting = True
                    self.protection_events += 1
                if self._protecting:
                    d = -1
                    self._peak = cfg.protection_peak_current
                else:
                    d = self._decide(mode, power, voltage, v_now)
                    if d == 0 or peak_current <= 0.0:
                        break
                    if d > 0 and q >= q_limit:
                        break  # never charge beyond the cut-off or the rated envelope
                    if d < 0 and q <= 0.0:
                        break
                    self._peak = peak_current
                self._direction = d
                self._phase = 0.0
            d = self._direction
            i, period = packet(v_now, self._peak, d, cfg, r)
            if math.isinf(period):
                # Stall: C_p discharges through R_s into a winding at zero volts, exactly
                # exponential over the rest of the sample; re-decided next sample.
                q_end = q * math.exp(-remaining * inv_c / r)
                du = 0.5 * (q * q - q_end * q_end) * inv_c
                self.capacitor_energy -= du
                self.loss_energy += du
                q = q_end
                self._direction = 0
                break
            if self._phase > 0.0 or remaining < period:
                use = min((1.0 - self._phase) * period, remaining)  # one (partial) packet
            else:
                # Whole packets in one chunk while nothing can change in between: not across
                # the voltage-mode target, the cut-off, the protection's release or zero.
                k = math.floor(remaining / period)
                if self._protecting:
                    k = min(k, max(1, math.floor((q_release - q) / (i * period))))
                elif mode == MODE_VOLTAGE:
                    k = min(k, max(1, math.floor((q_set - q) / (i * period))))
                if d > 0:
                    k = min(k, max(1, math.floor((q_limit - q) / (i * period))))
                use = k * period
            abort = False
            if d > 0 and q + i * use > q_limit:  # overvoltage protection cuts the packet
                use = (q_limit - q) / i
                abort = True
            elif d < 0 and q + i * use < 0.0:
                use = q / -i
                abort = True
            dq = i * use
            v_mid = (q + 0.5 * dq) * inv_c
            self.capacitor_energy += v_mid * dq
            if self._protecting:
                self.protection_energy -= v_mid * dq
            self.loss_energy += r * i * i * use
            t += use
            q += dq
            self.winding_energy += d * cfg.packet_energy(self._peak) * use / period
            phase = self._phase + use / period
            if abort:
                self._direction = 0
                self._phase = 0.0
            elif phase >= _PHASE_DONE:
                self.packets += int(phase + 1e-9)
                self._direction = 0
                self._phase = 0.0
            else:
                self._phase = phase
        return q - charge
