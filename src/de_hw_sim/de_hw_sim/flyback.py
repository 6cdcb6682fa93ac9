"""
Bidirectional flyback converter feeding a DE transducer: energy packets at sub-sample resolution.

Hoffstadt & Maas (2019), stack Eq. (5), Sections 2, 4.2, 5.3-5.4. Each packet is a BCM cycle
(:func:`de_models.flyback.bcm_packet`), completed across a sample boundary; the current is the
sample average. POWER runs the commanded direction at ``peak_current``; VOLTAGE is the hysteresis
control (Section 5.4). Charging stops at the cut-off (``max_energy``, ``max_voltage``) and at
``q_safe = min(sqrt(2 U_max C_p0), v_max C_p0)``; beyond the cut-off the protection discharges,
whatever the command. :class:`FlybackConverter` runs :func:`de_models.flyback.converter_sample` one
sample per call. Details: docs/STACK.md, "The flyback converter".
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

class FlybackError(BenchModelError):
    """The flyback converter was configured or driven with a value it cannot take."""


@dataclasses.dataclass(frozen=True)
class FlybackConfig:
    """Parameters of the bidirectional flyback converter (effective BCM values).
    ``magnetizing_inductance``: L_m, H (stack Eq. 5); ``input_voltage``: V_in, V; ``turns_ratio``:
    n = N_s / N_p; ``max_energy``: cut-off U_c,diel,max, J (Fig. 4; 1/2 6 nF (3 kV)^2);
    ``max_voltage``: cut-off v_p, V; ``protection_band``: the protection discharges to this far
    below the cut-off, V; ``protection_peak_current``: A (default ``max_peak_current``);
    ``hysteresis_band``: Delta v, V (Section 5.4); ``voltage_mode_peak_current``: A, when the
    command gives 0; ``max_peak_current``: largest accepted I_m,max, A."""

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
    """(i, T_S) of one BCM packet at ``voltage_p`` (V, clamped at 0): the average current into the
    C_p node (A, signed) and the period (s, ``math.inf`` when a discharge stalls). ``direction``:
    +1 charge, -1 discharge."""
    return bcm.bcm_packet(voltage_p, peak_current, direction, series_resistance,
                          config.input_voltage, config.turns_ratio,
                          config.magnetizing_inductance)


class FlybackConverter:
    """The converter with its packet state, the voltage-mode hysteresis and energy counters.
    Counters since construction or :meth:`reset`: ``packets``, ``winding_energy`` (J into the
    terminal, negative discharging), ``loss_energy`` (J in R_s), ``capacitor_energy`` (J into C_p),
    ``protection_events``, ``protection_energy`` (J). ``series_resistance``: R_s, ohm;
    ``rest_capacitance``: C_p0, F, for ``config.rated_charge``."""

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
        # the parameters of de_models.flyback.converter_sample (its F_* order)
        self._parameters = [config.magnetizing_inductance, config.input_voltage,
                            config.turns_ratio, config.max_energy, config.max_voltage,
                            config.hysteresis_band, config.voltage_mode_peak_current,
                            config.max_peak_current, config.protection_band,
                            config.protection_peak_current]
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
        """Power p' into C_p when running continuously at ``voltage_p`` (V), W (stack Eq. 5 less
        p_Re)."""
        i, _ = packet(voltage_p, peak_current, direction, self.config, self.series_resistance)
        return voltage_p * i

    def sample(
        self, dt: float, charge: float, capacitance: float, mode: int, power: int,
        voltage: float, peak_current: float,
    ) -> float:
        """Run the converter over one sample of ``dt`` (s); returns the charge moved into the C_p
        node, C.
        ``charge``: q_p at the start, C; ``capacitance``: C_p, F, constant over the sample (leakage
        is the stack model's); ``mode``: ``MODE_POWER`` (``power`` +1 / 0 / -1) or ``MODE_VOLTAGE``
        (``voltage`` v*, V); ``peak_current``: I_m,max, A (0: the configured default)."""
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
        (q, self._phase, self._direction, self._peak, self._hysteresis, self._protecting,
         packets, protection_events, self.protection_energy, self.winding_energy,
         self.loss_energy, self.capacitor_energy) = bcm.converter_sample(
            charge, capacitance, dt, mode == MODE_POWER, power, voltage, peak_current,
            self.rated_charge, self.series_resistance, self._parameters, 0, self._phase,
            self._direction, self._peak, self._hysteresis, self._protecting, float(self.packets),
            float(self.protection_events), self.protection_energy, self.winding_energy,
            self.loss_energy, self.capacitor_energy)
        self.packets = int(packets)
        self.protection_events = int(protection_events)
        return q - charge
