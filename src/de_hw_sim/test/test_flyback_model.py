"""Tests of the bidirectional flyback converter model (Hoffstadt & Maas 2019, stack Eq. 5)."""

import math

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
import pytest

from de_hw_sim.bench_model import Command
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.flyback import FlybackConverter
from de_hw_sim.flyback import FlybackError
from de_hw_sim.flyback import packet
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig

DT = 1.0 / 20000.0
R_S = 135e3
C_P = 6e-9
C_P0 = 6e-9  # F, the stack's rest capacitance (Table 1): the rated envelope


def _run(converter, q, n, mode=MODE_POWER, power=1, voltage=0.0, peak=8.0, leak=0.0):
    """Drive the converter alone on a fixed C_p for n samples; returns the charges."""
    charges = []
    for _ in range(n):
        q += converter.sample(DT, q, C_P, mode, power, voltage, peak)
        q -= leak * q
        charges.append(q)
    return charges


def test_packet_energy_and_power_proportional_to_peak_current():
    config = FlybackConfig()
    assert config.packet_energy(8.0) == pytest.approx(192e-6)  # stack Eq. (5), 1/2 L_m I^2
    converter = FlybackConverter(config, R_S, C_P0)
    p8 = converter.average_power(2000.0, 8.0, 1)
    p4 = converter.average_power(2000.0, 4.0, 1)
    assert p8 == pytest.approx(3.1, rel=0.02)  # W into C_p at 2 kV, n = 2490 (module doc)
    assert p8 / p4 == pytest.approx(2.0, rel=0.02)  # BCM: power ~ I_m,max (Fig. 9's ratio)
    _, period = packet(2000.0, 8.0, 1, config, R_S)
    assert 20e-6 < period < 60e-6  # 1-2 packets per 50 us sample


@pytest.mark.parametrize('power', [1, -1])
def test_packets_conserve_energy_up_to_the_series_resistance_loss(power):
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    q0 = C_P * (1200.0 if power > 0 else 2400.0)
    q1 = _run(converter, q0, 100, power=power)[-1]  # 5 ms: 65-110 packets
    delta_u = (q1 ** 2 - q0 ** 2) / (2 * C_P)
    assert converter.packets > 60
    # the winding moves whole packets (plus the one in progress)
    assert abs(converter.winding_energy) == pytest.approx(
        converter.packets * 192e-6, abs=192e-6)
    assert converter.loss_energy > 0.05 * abs(delta_u)
    # C_p receives the winding's energy less the R_s loss (charge), or gives both (discharge)
    assert delta_u == pytest.approx(converter.winding_energy - converter.loss_energy, rel=5e-3)
    assert delta_u == pytest.approx(converter.capacitor_energy, rel=1e-9)


def test_a_started_packet_completes_after_the_command_goes_off():
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    q = C_P * 2000.0
    q += converter.sample(DT, q, C_P, MODE_POWER, 1, 0.0, 8.0)
    assert converter.busy  # 50 us < one packet of 56 us (n = 2490, 2 kV, 8 A): in progress
    dq = converter.sample(DT, q, C_P, MODE_POWER, 0, 0.0, 8.0)
    assert dq > 0.0 and not converter.busy
    assert converter.packets == 1  # completed in the sample the command went off
    assert converter.sample(DT, q + dq, C_P, MODE_POWER, 0, 0.0, 8.0) == 0.0


def test_discharge_below_stall_voltage_is_resistive_and_stops_at_zero():
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    q = C_P * 200.0  # below v_stall = R_s I / (2 n) = 270 V
    charges = _run(converter, q, 100, power=-1)
    assert converter.packets == 0 and converter.winding_energy == 0.0
    # i = -v_p / R_s: exponential with R_s C_p = 0.81 ms over 5 ms
    assert charges[-1] == pytest.approx(q * math.exp(-5e-3 / (R_S * C_P)), rel=1e-9)
    assert min(charges) >= 0.0


def test_energy_step_at_8_amps_takes_a_few_ms_and_half_the_power_at_4_amps():
    times = {}
    for peak in (8.0, 4.0):
        bench = StackFlybackBench(StackFlybackBenchConfig(voltage_noise=0.0, current_noise=0.0))
        command = Command(mode=MODE_POWER, power=1, peak_current=peak)
        n = 0
        while bench.energy < 6.75e-3:  # Fig. 8's first step, 1.5 kV at 6 nF
            bench.simulate_block(command, 1, 0.0)
            n += 1
        times[peak] = n * DT
    assert 3e-3 < times[8.0] < 6e-3  # measured 4.65 ms
    assert times[4.0] / times[8.0] == pytest.approx(2.0, rel=0.05)


def test_hysteresis_voltage_mode_holds_the_30_volt_band():
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    # an exaggerated leakage (tau = 20 ms) makes the control re-trigger many times
    charges = _run(converter, 0.0, 4000, mode=MODE_VOLTAGE, power=0, voltage=2000.0,
                   peak=0.0, leak=DT / 20e-3)
    volts = [q / C_P for q in charges[400:]]
    packet_step = 192e-6 / (C_P * 2000.0)  # one packet moves v_p by 16 V at 2 kV
    assert min(volts) > 2000.0 - 30.0 - 10.0  # leakage between decisions: < 10 V
    assert max(volts) < 2000.0 + packet_step + 1.0
    assert max(volts) - min(volts) > 25.0  # it does cycle through the band


def test_hysteresis_discharges_to_a_lower_setpoint():
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    charges = _run(converter, C_P * 2500.0, 400, mode=MODE_VOLTAGE, power=0,
                   voltage=1500.0, peak=8.0)
    assert charges[-1] / C_P == pytest.approx(1500.0, abs=30.0)


def test_cut_off_energy_never_exceeded_whatever_the_command():
    config = FlybackConfig()
    bench = StackFlybackBench(StackFlybackBenchConfig(voltage_noise=0.0, current_noise=0.0))
    command = Command(mode=MODE_POWER, power=1, peak_current=8.0)
    energies = []
    for _ in range(1200):  # 60 ms of full charging
        out = bench.simulate_block(command, 1, 0.0)
        energies.append(out.truth.energy)
    assert max(energies) <= config.max_energy * (1.0 + 1e-9)
    # the rated envelope binds first: the Maxwell pressure compresses the free stack
    # (C_p > C_p0), so it ends at the rated charge, 25.4 mJ here, 27 mJ once released
    assert out.truth.charge == pytest.approx(config.rated_charge(C_P0), rel=1e-3)
    assert 0.5 * out.truth.charge ** 2 / C_P0 <= config.max_energy * (1.0 + 1e-9)
    assert energies[-1] == pytest.approx(25.35e-3, rel=0.01)
    command = Command(mode=MODE_VOLTAGE, voltage=3500.0)
    for _ in range(200):
        out = bench.simulate_block(command, 1, 0.0)
        assert out.truth.energy <= config.max_energy * (1.0 + 1e-9)


@pytest.mark.parametrize(('field', 'value'), [('magnetizing_inductance', 0.0),
                                              ('turns_ratio', -5.0), ('max_energy', math.nan)])
def test_bad_flyback_config_raises_naming_the_field(field, value):
    with pytest.raises(FlybackError, match=f'FlybackConfig.{field} must be finite and > 0'):
        FlybackConfig(**{field: value})


def test_bad_flyback_arguments_raise():
    with pytest.raises(FlybackError, match='voltage_mode_peak_current .* must not exceed'):
        FlybackConfig(voltage_mode_peak_current=12.0)
    with pytest.raises(FlybackError, match='series_resistance must be finite and > 0'):
        FlybackConverter(FlybackConfig(), 0.0, C_P0)
    converter = FlybackConverter(FlybackConfig(), R_S, C_P0)
    with pytest.raises(FlybackError, match='peak_current 20.0 A exceeds'):
        converter.sample(DT, 0.0, C_P, MODE_POWER, 1, 0.0, 20.0)
