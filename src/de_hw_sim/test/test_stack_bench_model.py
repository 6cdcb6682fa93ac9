"""Tests of the stack bench: stack transducer + flyback converter + sensors (Section 5.1)."""

import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import MODE_POWER
from de_hw_sim.bench_model import MODE_VOLTAGE
from de_hw_sim.stack import StackConfig
from de_hw_sim.stack import static_strain
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig

QUIET = dict(voltage_noise=0.0, current_noise=0.0, displacement_noise=0.0, force_noise=0.0)


def _commands(rng, n_blocks):
    """A mixed command sequence: POWER charge/off/discharge at 4-8 A, then VOLTAGE steps."""
    commands = []
    for k in range(n_blocks):
        if k < n_blocks // 2:
            power = 1 if k < n_blocks // 4 else int(rng.integers(-1, 2))
            commands.append(Command(mode=MODE_POWER, power=power,
                                    peak_current=float(rng.choice([4.0, 8.0]))))
        else:
            commands.append(Command(mode=MODE_VOLTAGE, voltage=1500.0 + 500.0 * (k % 3)))
    return commands


def _run_blocks(bench, commands, block, loads):
    """Apply each command for 20 samples, as blocks of ``block`` samples; collect the stream."""
    volts, amps, truths = [], [], []
    for command, load in zip(commands, loads):
        for _ in range(20 // block):
            out = bench.simulate_block(command, block, load)
            volts.append(out.voltage)
            amps.append(out.current)
        truths.append(out.truth)
    return np.concatenate(volts), np.concatenate(amps), truths


@pytest.mark.parametrize('noise', [False, True])
def test_one_sample_and_twenty_sample_blocks_give_the_same_trajectory(noise):
    rng = np.random.default_rng(7)
    commands = _commands(rng, 120)  # 120 ms
    loads = np.where(np.arange(120) > 90, 1.0, 0.0)
    config = StackFlybackBenchConfig(seed=3) if noise else StackFlybackBenchConfig(**QUIET)
    v1, i1, t1 = _run_blocks(StackFlybackBench(config), commands, 1, loads)
    v20, i20, t20 = _run_blocks(StackFlybackBench(config), commands, 20, loads)
    # the signal noise is drawn per sample, so the streams agree even with noise on
    np.testing.assert_allclose(v1, v20, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(i1, i20, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose([t.charge for t in t1], [t.charge for t in t20], rtol=1e-12)
    if not noise:
        np.testing.assert_allclose([t.strain for t in t1], [t.strain for t in t20],
                                   rtol=1e-12, atol=1e-16)
    assert max(t.voltage_p for t in t20) > 1400.0  # the run did charge the stack


def test_block_output_shapes_and_sample_rate():
    bench = StackFlybackBench()
    assert bench.sample_rate == 20000.0
    for n in (1, 20):
        out = bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=8.0), n, 0.0)
        assert out.voltage.shape == (n,) and out.current.shape == (n,)
    assert bench.sample_index == 21


@pytest.mark.parametrize(('voltage', 'notes'), [(1500.0, 0.0089), (2000.0, 0.0159),
                                                (2500.0, 0.0248)])
def test_static_strain_under_hysteresis_voltage_control(voltage, notes):
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET))
    command = Command(mode=MODE_VOLTAGE, voltage=voltage)
    for _ in range(150):  # 150 ms: charging takes < 10 ms, the Maxwell element 11 ms
        out = bench.simulate_block(command, 20, 0.0)
    v_p = out.truth.voltage_p
    assert voltage - 31.0 < v_p < voltage + 17.0  # the 30 V band, one packet above
    assert out.truth.strain == pytest.approx(static_strain(v_p), rel=2e-3)
    # against the notes' 0.89 / 1.59 / 2.48 %: C_p(eps) raises it 1-6 %, the band -4 %
    assert out.truth.strain == pytest.approx(notes, rel=0.07)


def test_tensile_load_of_2_newtons_reduces_the_strain():
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET, initial_voltage=2500.0))
    command = Command(mode=MODE_VOLTAGE, voltage=2500.0)
    for _ in range(50):
        free = bench.simulate_block(command, 20, 0.0).truth
    for _ in range(150):
        loaded = bench.simulate_block(command, 20, 2.0).truth
    assert free.strain == pytest.approx(static_strain(free.voltage_p), rel=2e-3)
    assert loaded.strain == pytest.approx(static_strain(loaded.voltage_p, 2.0), rel=2e-3)
    assert loaded.strain == pytest.approx(0.0129, rel=0.05)  # notes: ~1.23 % without C_p(eps)
    assert loaded.force == 2.0
    # at held voltage the capacitance drops with the strain: charge and energy drop (Fig. 7)
    assert loaded.charge < 0.985 * free.charge


def test_measurements_follow_eq_12_and_the_truth_is_consistent():
    config = StackFlybackBenchConfig(**QUIET)
    bench = StackFlybackBench(config)
    out = None
    for _ in range(6):  # 6 ms of charging at 8 A: about 11 mJ, below the cut-off
        out = bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=8.0), 20, 0.0)
    truth = out.truth
    stack = StackConfig()
    # v_DE = v_p + R_s i_DE (Eq. 12): 2 mA charging current lifts the terminal by ~260 V
    v_p_est = out.voltage[-1] - stack.series_resistance * out.current[-1]
    assert v_p_est == pytest.approx(truth.voltage_p, rel=1e-2)
    assert out.voltage[-1] - truth.voltage_p > 200.0
    assert truth.energy == pytest.approx(0.5 * truth.charge ** 2 / truth.capacitance)
    assert truth.displacement == pytest.approx(truth.strain * stack.height)
    assert truth.capacitance == pytest.approx(stack.capacitance_0 / (1 - truth.strain) ** 1.85)


def test_noise_levels_are_as_configured():
    bench = StackFlybackBench(StackFlybackBenchConfig(seed=11, initial_voltage=2000.0))
    out = bench.simulate_block(Command(mode=MODE_POWER, power=0), 20000, 0.5)
    # differences remove the slow leakage decay (tau_p = 24 s) under the white noise
    assert np.std(np.diff(out.voltage)) / np.sqrt(2) == pytest.approx(2.0, rel=0.03)  # 4 V^2
    assert np.std(np.diff(out.current)) / np.sqrt(2) == pytest.approx(2e-6, rel=0.03)
    strains, forces = [], []
    for _ in range(400):
        truth = bench.simulate_block(Command(mode=MODE_POWER, power=0), 1, 0.5).truth
        strains.append(truth.strain)
        forces.append(truth.force)
    assert np.std(forces) == pytest.approx(5e-3, rel=0.15)
    assert np.std(np.diff(strains)) / np.sqrt(2) == pytest.approx(0.5e-6 / 9.6e-3, rel=0.15)


@pytest.mark.parametrize(('kwargs', 'match'), [
    (dict(sample_rate=0.0), 'sample_rate must be finite and > 0'),
    (dict(voltage_noise=-1.0), 'voltage_noise must be finite and >= 0'),
    (dict(seed=-2), 'seed must be an int >= 0'),
    (dict(substeps=0), 'substeps must be an int >= 1'),
    (dict(initial_voltage=4000.0), 'above the cut-off max_energy'),
    (dict(stack=None), 'stack must be a StackConfig'),
])
def test_bad_bench_config_raises_with_a_clear_message(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        StackFlybackBenchConfig(**kwargs)


def test_bad_block_arguments_raise():
    bench = StackFlybackBench()
    with pytest.raises(BenchModelError, match='n_samples must be an int >= 1, got 0'):
        bench.simulate_block(Command(), 0, 0.0)
    with pytest.raises(BenchModelError, match='load_force must be finite'):
        bench.simulate_block(Command(), 1, float('nan'))
