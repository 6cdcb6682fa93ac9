"""Tests of the tube + HVA bench (BenchModel protocol, no ROS)."""

import math

from de_node_common.codes import MODE_POWER
import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube_bench import TubeHvaBench
from de_hw_sim.tube_bench import TubeHvaBenchConfig


def _hold(bench: TubeHvaBench, voltage: float, n_blocks: int, block: int = 32):
    out = None
    for _ in range(n_blocks):
        out = bench.simulate_block(Command(voltage=voltage), block, 0.0)
    return out


def test_block_size_does_not_change_the_samples():
    quiet = TubeHvaBenchConfig(noise=False)
    one, two = TubeHvaBench(quiet), TubeHvaBench(quiet)
    a = one.simulate_block(Command(voltage=800.0), 64, 0.0)
    b1 = two.simulate_block(Command(voltage=800.0), 32, 0.0)
    b2 = two.simulate_block(Command(voltage=800.0), 32, 0.0)
    np.testing.assert_array_equal(a.voltage, np.concatenate([b1.voltage, b2.voltage]))
    np.testing.assert_allclose(a.current, np.concatenate([b1.current, b2.current]),
                               rtol=1e-12, atol=1e-18)
    assert a.truth == b2.truth  # exact: each sample stepped by the same code, any block length
    assert one.next_index == two.next_index == 64


def test_same_seed_same_noisy_samples_and_other_seed_differs():
    a = TubeHvaBench(TubeHvaBenchConfig(seed=5)).simulate_block(Command(voltage=100.0), 32, 0.0)
    b = TubeHvaBench(TubeHvaBenchConfig(seed=5)).simulate_block(Command(voltage=100.0), 32, 0.0)
    c = TubeHvaBench(TubeHvaBenchConfig(seed=6)).simulate_block(Command(voltage=100.0), 32, 0.0)
    np.testing.assert_array_equal(a.current, b.current)  # exact: the same code run twice
    assert not np.array_equal(a.current, c.current)


def test_probe_current_amplitude_at_32hz():
    bench = TubeHvaBench(TubeHvaBenchConfig(seed=1))
    _hold(bench, 0.0, 4)
    out = bench.simulate_block(Command(voltage=0.0), 64, 0.0)
    spectrum = np.fft.rfft(out.current)
    amplitude = 2.0 / 64 * abs(spectrum[2])  # bin 2 of 64 samples at 1024 Hz = 32 Hz
    expected = 2.0 * math.pi * 32.0 * out.truth.capacitance * 100.0
    assert amplitude == pytest.approx(expected, rel=2e-3)
    assert amplitude == pytest.approx(12.4e-6, rel=0.01)
    # Capacitance from the reactance (tube Eq. (4)) of the measured phasors.
    z = np.fft.rfft(out.voltage)[2] / spectrum[2]
    assert -1.0 / (2.0 * math.pi * 32.0 * z.imag) == pytest.approx(out.truth.capacitance,
                                                                   rel=2e-3)


def test_measured_current_noise_is_in_the_budget():
    noisy = TubeHvaBench(TubeHvaBenchConfig(seed=2))
    quiet = TubeHvaBench(TubeHvaBenchConfig(noise=False))
    diff = []
    for _ in range(40):
        a = noisy.simulate_block(Command(voltage=1000.0), 32, 0.0)
        b = quiet.simulate_block(Command(voltage=1000.0), 32, 0.0)
        diff.append(a.current - b.current)
    rms = float(np.std(np.concatenate(diff)))
    assert 4.5e-9 < rms < 10e-9


def test_static_displacement_and_truth_consistency():
    bench = TubeHvaBench(TubeHvaBenchConfig(seed=3))
    out = _hold(bench, 2000.0, 32 * 80)  # 80 s, eight creep time constants
    t = out.truth
    assert 0.4e-3 < t.displacement < 0.7e-3
    assert t.strain == pytest.approx(t.displacement / 0.110)
    assert math.isnan(t.force)
    assert t.capacitance > bench.tube.rest_capacitance * 1.01
    # Laser noise is a few um around the true elongation.
    assert t.displacement == pytest.approx(bench.last_displacement[-1], abs=15e-6)


def test_voltage_p_follows_eq1_at_dc():
    tube = TubeConfig(electrode_resistance=1e6, leakage_resistance=1e8)
    bench = TubeHvaBench(TubeHvaBenchConfig(tube=tube, probe_amplitude=0.0, noise=False))
    out = _hold(bench, 1000.0, 8)
    assert out.truth.voltage_p == pytest.approx(1000.0 * 1e8 / (2e6 + 1e8), rel=1e-4)


def test_truth_charge_and_energy_are_what_the_terminal_delivered():
    # probe off, no noise, charge-conserving current samples: 1.5 kV held for 2.5 s
    bench = TubeHvaBench(TubeHvaBenchConfig(noise=False, probe_amplitude=0.0,
                                            current_sampling='mean'))
    tube = bench.config.tube
    charge = 0.0
    for _ in range(80):
        out = bench.simulate_block(Command(voltage=1500.0), 32, 0.0)
        # the terminal current less the leakage through R_l charges C (Fig. 1 (a))
        i = bench.last_current - bench.last_voltage / (tube.series_resistance
                                                       + tube.leakage_resistance)
        charge += float(np.sum(i)) / bench.sample_rate
    v_p = 1500.0 * tube.leakage_resistance / (tube.series_resistance + tube.leakage_resistance)
    truth = out.truth
    assert truth.voltage_p == pytest.approx(v_p, rel=1e-6)  # the DC divider of tube Eq. (1)
    assert truth.charge == pytest.approx(charge, rel=1e-3)
    assert truth.energy == pytest.approx(0.5 * charge * v_p, rel=1e-3)  # U = Q v_p / 2


def test_charge_balance_over_a_held_command():
    bench = TubeHvaBench(TubeHvaBenchConfig(noise=False))
    first = _hold(bench, 1500.0, 1)
    charges, currents = [first.truth.charge], [bench.last_current[-1:]]
    volts = [bench.last_voltage[-1:]]
    for _ in range(64):
        out = bench.simulate_block(Command(voltage=1500.0), 32, 0.0)
        currents.append(bench.last_current)
        volts.append(bench.last_voltage)
        charges.append(out.truth.charge)
    tube = bench.config.tube
    # Terminal current minus the leakage through R_l is the charge moved onto C
    # (the capacitance creeps up at the held voltage).
    i = np.concatenate(currents)
    i -= np.concatenate(volts) / (tube.series_resistance + tube.leakage_resistance)
    moved = charges[-1] - charges[0]
    integrated = float(np.sum(i[:-1] + i[1:]) / 2.0 / 1024.0)
    assert moved > 5e-9
    assert integrated == pytest.approx(moved, rel=0.01)


def test_power_command_is_rejected():
    bench = TubeHvaBench()
    with pytest.raises(BenchModelError, match='VOLTAGE commands only'):
        bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=1.0), 32, 0.0)


def test_bad_block_length_is_rejected():
    with pytest.raises(BenchModelError, match='n_samples must be an integer >= 1'):
        TubeHvaBench().simulate_block(Command(voltage=0.0), 0, 0.0)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'probe_frequency': 600.0}, 'probe_frequency must be in'),
    ({'sample_rate': -1.0}, 'sample_rate must be finite and > 0'),
    ({'probe_amplitude': -5.0}, 'probe_amplitude must be finite and >= 0'),
    ({'seed': -1}, 'seed must be an integer >= 0'),
    ({'laser_noise': math.nan}, 'laser_noise must be finite'),
    ({'tube': {'thickness': 1.0}}, 'tube must be a TubeConfig'),
])
def test_bad_bench_config_is_rejected(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        TubeHvaBenchConfig(**kwargs)


def test_mean_current_sampling_conserves_the_step_charge():
    from de_hw_sim.bench_model import Command

    def run(sampling):
        bench = TubeHvaBench(TubeHvaBenchConfig(noise=False, probe_amplitude=0.0,
                                                current_sampling=sampling))
        charge, volts = 0.0, 0.0
        for k in range(40):  # a staircase up to 1 kV, 25 V per 32-sample block
            volts = min(1000.0, volts + 25.0)
            out = bench.simulate_block(Command(voltage=volts), 32, 0.0)
            charge += float(np.sum(bench.last_current)) / bench.sample_rate
        return charge, out.truth.charge

    q_inst, q_true = run('instantaneous')
    q_mean, _ = run('mean')
    # the step charges never reach instantaneous samples; the mean samples carry them
    assert q_inst < 0.05 * q_true
    assert q_mean == pytest.approx(q_true, rel=0.02)
