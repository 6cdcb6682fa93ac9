"""
Bidirectional flyback converter feeding a DE transducer: energy packets at sub-sample resolution.

Hoffstadt & Maas (2019), stack Eq. (5), Sections 2, 4.2, 5.3-5.4. Each packet is a BCM cycle
(:func:`de_models.flyback.bcm_packet`), simulated packet by packet inside each sample and
completed across a sample boundary; the current is the sample average. POWER mode runs the
commanded direction at ``peak_current``; VOLTAGE mode is the converter's hysteresis control
(Section 5.4). Charging stops at the cut-off (``max_energy``, ``max_voltage`` at the present
C_p) and at the rated envelope ``q_safe = min(sqrt(2 U_max C_p0), v_max C_p0)``; beyond the
cut-off the over-voltage protection discharges, whatever the command. Derivations, the
identified parameters and the protection's measurements: docs/STACK.md, "The flyback
converter". :class:`FlybackConverter` is the readable reference of the bench kernel's loop
(:mod:`de_hw_sim.stack_kernel`).
"""

from __future__ import annotations

import dataclasses
import math

from de_models import flyback as bcm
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
    """Parameters of the bidirectional flyback converter (effective BCM values, see module doc).
    ``magnetizing_inductance``: L_m, primary side, H (stack Eq. 5); ``input_voltage``: primary
    (low-voltage side) supply V_in, V; ``turns_ratio``: n = N_s / N_p, 1; ``max_energy``: cut-off
    U_c,diel,max, J (Fig. 4); default 1/2 6 nF (3 kV)^2; ``max_voltage``: cut-off voltage across
    C_p, V (3 kV: U_c,diel,max at C_p0 = 6 nF); ``protection_band``: the over-voltage protection
    discharges until v_p is this far below the cut-off voltage, V; ``protection_peak_current``:
    I_m,max of the protection's discharge packets, A (the converter's largest,
    ``max_peak_current``, by default); ``hysteresis_band``: voltage-mode threshold Delta v, V
    (Section 5.4); ``voltage_mode_peak_current``: I_m,max in VOLTAGE mode when the command gives 0,
    A; ``max_peak_current``: largest accepted I_m,max, A."""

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
        """The rated envelope as a charge: min(sqrt(2 U_max C_p0), v_max C_p0), C (module doc).
        ``rest_capacitance``: C_p0, the stack's capacitance at zero strain, F."""
        return min(math.sqrt(2.0 * self.max_energy * rest_capacitance),
                   self.max_voltage * rest_capacitance)

    def packet_energy(self, peak_current: float) -> float:
        """Delta U_max = L_m I_m,max^2 / 2, J (stack Eq. 5)."""
        return bcm.packet_energy(self.magnetizing_inductance, peak_current)


def packet(
    voltage_p: float, peak_current: float, direction: int, config: FlybackConfig,
    series_resistance: float,
) -> tuple[float, float]:
    """Average current and period of one BCM packet at the capacitor voltage ``voltage_p``.
    ``voltage_p``: v_p, V (clamped at 0); ``peak_current``: I_m,max, A, > 0; ``direction``: +1
    charge, -1 discharge; ``series_resistance``: R_s, ohm; returns (i, T_S): average current into
    the C_p node over the period, A (signed), and T_S, s (``math.inf`` in the discharge stall
    regime, see module doc)."""
    return bcm.bcm_packet(voltage_p, peak_current, direction, series_resistance,
                          config.input_voltage, config.turns_ratio,
                          config.magnetizing_inductance)


class FlybackConverter:
    """The converter with its packet state, the voltage-mode hysteresis and energy counters.
    Counters (since construction or :meth:`reset`): ``packets`` completed, ``winding_energy`` (J,
    delivered by the winding to the terminal, negative when discharging), ``loss_energy`` (J,
    dissipated in R_s), ``capacitor_energy`` (J, delivered into C_p, i.e. integral of v_p i dt,
    before leakage); ``protection_events`` (over-voltage protection trips, module doc) and
    ``protection_energy`` (J taken out of C_p by them).
    ``series_resistance``: the transducer's R_s, ohm (Table 1: 135 kOhm); ``rest_capacitance``: the
    transducer's C_p0, F (Table 1: 6 nF): the rated envelope (module doc) is
    ``config.rated_charge(rest_capacitance)``."""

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
        """Power p' into C_p when running continuously at ``voltage_p``, W (stack Eq. 5 less p_Re).
        ``voltage_p``: v_p, V; ``peak_current``: I_m,max, A; ``direction``: +1 charge, -1
        discharge."""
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
        """Run the converter over one sample of length ``dt`` and return the charge it moves.
        ``C_p`` is taken as constant over the sample (the strain moves little in 50 us); the
        leakage through R_p is the stack model's business. Beyond the cut-off the over-voltage
        protection discharges, whatever the command (module doc).
        ``dt``: sample period, s; ``charge``: q_p at the start of the sample, C; ``capacitance``:
        C_p over the sample, F; ``mode``: ``MODE_POWER`` or ``MODE_VOLTAGE``; ``power``: +1 / 0 /
        -1 (mode POWER); ``voltage``: commanded v*, V (mode VOLTAGE); ``peak_current``: I_m,max, A
        (0 in VOLTAGE mode: the configured default); returns charge moved into the C_p node during
        the sample, C (sample-average current times ``dt``)."""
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
