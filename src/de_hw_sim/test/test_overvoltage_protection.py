"""
The flyback's over-voltage protection: beyond the cut-off it discharges, whatever
the command.

Releasing a compressive load lets the stack relax: C_p falls and, at constant charge, v_p and
the field energy q^2 / (2 C_p) rise. Before the rated envelope (the converter never
charges beyond the charge that holds 27 mJ / 3 kV on C_p0) a -50 N release from the cut-off
under POWER +1 at 8 A ended at 42 mJ and 3.56 kV without the protection; now a release stays
within the rating and the protection has nothing to do. It still acts beyond the cut-off, e.g.
when a tensile load rises (C_p falls below C_p0 at constant charge).

Tolerance, stated once: the cut-off and the protection act at packet boundaries, so the state
may pass the cut-off by one energy packet at the protection's peak current (Delta U_max =
L_m I^2 / 2 = 0.3 mJ at 10 A, stack Eq. 5) and by the voltage that packet moves at 3 kV on
C_p0 = 6 nF (16.7 V).
"""

import math

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
import numpy as np
import pytest

from de_hw_sim.bench_model import Command
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.flyback import FlybackConverter
from de_hw_sim.flyback import FlybackError
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig

QUIET = dict(voltage_noise=0.0, current_noise=0.0, displacement_noise=0.0, force_noise=0.0)
CONFIG = FlybackConfig()
CUT_OFF_VOLTAGE = 3000.0  # V, FlybackConfig.max_voltage (U_c,diel,max at C_p0 = 6 nF)
PACKET = CONFIG.packet_energy(CONFIG.max_peak_current)  # J, 0.3 mJ at 10 A
ENERGY_MAX = CONFIG.max_energy + PACKET  # J
VOLTAGE_MAX = CUT_OFF_VOLTAGE + PACKET / (6.0e-9 * CUT_OFF_VOLTAGE)  # V, + 16.7 V
CHARGE_8A = Command(mode=MODE_POWER, power=1, peak_current=8.0)
DT = 1.0 / 20000.0
R_S = 135e3
C_P0 = 6.0e-9  # F, Table 1: the rated envelope (FlybackConverter.rated_charge)


def _run(loads_per_ms, command=CHARGE_8A, block=20):
    """Run the quiet bench 1 ms per load value; the truth after every block."""
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET))
    energy, voltage = [], []
    for load in loads_per_ms:
        for _ in range(20 // block):
            out = bench.simulate_block(command, block, load)
            energy.append(out.truth.energy)
            voltage.append(out.truth.voltage_p)
    return bench, np.array(energy), np.array(voltage)


def test_under_compression_it_charges_to_the_rated_envelope_not_to_the_cut_off():
    # -50 N compresses the stack (C_p 10.5 nF); the cut-off would allow 27 mJ,
    # the rated envelope stops at the charge that holds 27 mJ on C_p0 (15.8 mJ here)
    bench, energy, voltage = _run([-50.0] * 30)
    q = bench.state[3]
    assert q == pytest.approx(CONFIG.rated_charge(C_P0), rel=1e-3)
    assert q <= CONFIG.rated_charge(C_P0) * (1.0 + 1e-9)
    assert energy[-1] < 0.6 * CONFIG.max_energy and voltage[-1] < 1800.0
    assert bench.protection_events == 0


@pytest.mark.parametrize('force', [-50.0, -150.0, -300.0])
def test_a_compressive_load_released_at_once_stays_within_the_rating(force):
    # before the rated envelope -50 N released at once from the cut-off peaked at
    # 34 mJ / 3.09 kV with the protection (42 mJ / 3.56 kV without); now the released stack
    # holds at most the rated charge on C_p0 and the Maxwell pressure keeps C_p above C_p0
    bench, energy, voltage = _run([force] * 40 + [0.0] * 20, block=1)  # every sample judged
    assert energy.max() <= CONFIG.max_energy  # measured 25.1 (-50 N), 24.8, 24.7 mJ
    assert voltage.max() <= CUT_OFF_VOLTAGE  # 2.79, 2.76, 2.74 kV
    assert bench.protection_events == 0  # nothing to protect: the cut-off is never passed
    assert energy[-1] == pytest.approx(energy.max(), rel=0.02)  # POWER +1: held near it


@pytest.mark.parametrize('force', [-50.0, -150.0])
def test_a_load_released_within_the_converters_power_never_crosses_the_cut_off(force):
    # the load released in 20 equal steps over 20 ms (every sample judged)
    ramp = [force * (1.0 - k / 20.0) for k in range(1, 21)]
    bench, energy, voltage = _run([force] * 30 + ramp + [0.0] * 10, block=1)
    assert energy.max() <= CONFIG.max_energy  # measured 25.06 (-50 N), 24.71 mJ (-150 N)
    assert voltage.max() <= CUT_OFF_VOLTAGE
    assert bench.protection_events == 0


def test_a_rising_tensile_load_is_discharged_back_below_the_cut_off():
    # The protection still acts beyond the cut-off: at the cut-off voltage under 10 N of
    # tension (C_p < C_p0), more tension (40 N) lowers C_p further and raises v_p at constant
    # charge with the converter idle.
    bench, energy, voltage = _run([10.0] * 30 + [40.0] * 30)
    after = slice(35, None)  # from 5 ms after the step on
    assert voltage[:30].max() <= VOLTAGE_MAX
    assert voltage.max() > 3100.0  # the step passes the cut-off voltage ...
    assert bench.protection_events >= 1 and bench.protection_energy > 5.0e-3
    assert voltage[after].max() <= VOLTAGE_MAX  # ... and the protection brings it back


def test_a_tensile_load_is_held_at_the_cut_off_voltage():
    # 10 N of tension stretches the stack (eps < 0, C_p < C_p0): 3 kV binds before 27 mJ
    bench, energy, voltage = _run([10.0] * 60)
    assert voltage.max() <= VOLTAGE_MAX
    assert voltage[-1] == pytest.approx(CUT_OFF_VOLTAGE, abs=1.0)
    assert energy.max() < CONFIG.max_energy
    assert bench.state[0] < 0.0


@pytest.mark.parametrize('command', [
    (MODE_POWER, 1, 0.0, 8.0), (MODE_POWER, 1, 0.0, 4.0), (MODE_POWER, 0, 0.0, 0.0),
    (MODE_POWER, -1, 0.0, 4.0), (MODE_VOLTAGE, 0, 3500.0, 0.0), (MODE_VOLTAGE, 0, 2990.0, 8.0),
])
def test_beyond_the_cut_off_it_discharges_whatever_the_command(command):
    mode, power, voltage, peak = command
    converter = FlybackConverter(CONFIG, R_S, C_P0)
    c_p = 6.0e-9
    q = c_p * 3200.0  # 30.7 mJ: beyond both 27 mJ and 3 kV
    dq = converter.sample(DT, q, c_p, mode, power, voltage, peak)
    assert dq < 0.0 and converter.protecting and converter.protection_events == 1
    for _ in range(400):  # 20 ms
        q += converter.sample(DT, q, c_p, mode, power, voltage, peak)
        assert q / c_p <= 3200.0
    assert not converter.protecting
    assert converter.protection_events == 1  # one trip; the command's own cut-off holds after
    release = CUT_OFF_VOLTAGE - CONFIG.protection_band
    packet_volts = PACKET / (c_p * release)
    assert q / c_p <= CUT_OFF_VOLTAGE * (1.0 + 1e-9)
    if mode == MODE_POWER and power == 0:
        # released 30 V below the cut-off (within one 10 A packet) and left idle there
        assert q / c_p == pytest.approx(release, abs=packet_volts)
    if mode == MODE_POWER and power == 1:
        assert q / c_p == pytest.approx(CUT_OFF_VOLTAGE, rel=1e-9)  # charged back to it


def test_a_charging_packet_in_progress_is_cut_when_the_cut_off_falls_below_the_charge():
    converter = FlybackConverter(CONFIG, R_S, C_P0)
    q = 6.0e-9 * 2900.0
    q += converter.sample(DT, q, 6.0e-9, MODE_POWER, 1, 0.0, 8.0)
    assert converter.busy  # a charging packet runs on into the next sample
    c_low = 5.5e-9  # C_p has fallen: 3.2 kV, beyond the cut-off
    dq = converter.sample(DT, q, c_low, MODE_POWER, 1, 0.0, 8.0)
    assert dq < 0.0 and converter.protection_events == 1


def test_below_the_cut_off_the_protection_changes_nothing():
    # the mixed command sequence of test_stack_bench_model (4-8 A, POWER and VOLTAGE, a load)
    # with protection parameters far apart: the same trajectory to the bit, no trip
    rng = np.random.default_rng(7)
    commands = []
    for k in range(120):
        if k < 60:
            power = 1 if k < 30 else int(rng.integers(-1, 2))
            commands.append(Command(mode=MODE_POWER, power=power,
                                    peak_current=float(rng.choice([4.0, 8.0]))))
        else:
            commands.append(Command(mode=MODE_VOLTAGE, voltage=1500.0 + 500.0 * (k % 3)))
    runs = []
    for flyback in (FlybackConfig(), FlybackConfig(protection_band=200.0,
                                                   protection_peak_current=2.0)):
        bench = StackFlybackBench(StackFlybackBenchConfig(flyback=flyback, seed=3))
        out = [bench.simulate_block(c, 20, 1.0 if k > 90 else 0.0)
               for k, c in enumerate(commands)]
        runs.append((np.concatenate([o.current for o in out]),
                     np.array([o.truth.energy for o in out]), bench.protection_events))
    assert runs[0][2] == runs[1][2] == 0
    # exact: the protection never acts, so both run the same code on the same inputs
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][1].max() > 10e-3  # it did charge


@pytest.mark.parametrize(('kwargs', 'match'), [
    (dict(protection_peak_current=12.0), 'protection_peak_current .* must not exceed'),
    (dict(max_voltage=math.nan), 'FlybackConfig.max_voltage must be finite and > 0'),
    (dict(protection_band=0.0), 'FlybackConfig.protection_band must be finite and > 0'),
])
def test_bad_protection_config_raises_naming_the_field(kwargs, match):
    with pytest.raises(FlybackError, match=match):
        FlybackConfig(**kwargs)


def test_an_initial_voltage_above_the_cut_off_voltage_is_refused():
    from de_hw_sim.bench_model import BenchModelError

    with pytest.raises(BenchModelError, match='above the cut-off max_voltage 2000.0 V'):
        StackFlybackBenchConfig(flyback=FlybackConfig(max_voltage=2000.0), initial_voltage=2100.0)


def test_the_cut_off_defaults_are_27_mJ_and_3_kV():
    assert CONFIG.max_voltage == CUT_OFF_VOLTAGE
    assert CONFIG.max_energy == pytest.approx(27.0e-3, rel=1e-12)  # the rated 27 mJ
    assert CONFIG.protection_peak_current == CONFIG.max_peak_current == 10.0
