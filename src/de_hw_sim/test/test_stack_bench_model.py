"""Tests of the stack bench: stack transducer + flyback converter + sensors (Section 5.1)."""

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.models import make_bench_model
from de_hw_sim.models import ModelOptions
from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_models.stack import elastic_tension
from de_models.stack import StackParameters
from de_models.stack import static_strain_at_voltage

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
    assert out.truth.strain == pytest.approx(static_strain_at_voltage(v_p), rel=2e-3)
    # against the notes' 0.89 / 1.59 / 2.48 %: C_p(eps) raises it 1-6 %, the band -4 %
    assert out.truth.strain == pytest.approx(notes, rel=0.07)


def test_tensile_load_of_2_newtons_reduces_the_strain():
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET, initial_voltage=2500.0))
    command = Command(mode=MODE_VOLTAGE, voltage=2500.0)
    for _ in range(50):
        free = bench.simulate_block(command, 20, 0.0).truth
    for _ in range(150):
        loaded = bench.simulate_block(command, 20, 2.0).truth
    assert free.strain == pytest.approx(static_strain_at_voltage(free.voltage_p), rel=2e-3)
    assert loaded.strain == pytest.approx(static_strain_at_voltage(loaded.voltage_p, 2.0),
                                          rel=2e-3)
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
    stack = StackParameters()
    # v_DE = v_p + R_s i_DE (stack Eq. 12): 2 mA charging current lifts the terminal by ~260 V
    v_p_est = out.voltage[-1] - stack.r_s * out.current[-1]
    assert v_p_est == pytest.approx(truth.voltage_p, rel=1e-2)
    assert out.voltage[-1] - truth.voltage_p > 200.0
    assert truth.displacement == pytest.approx(truth.strain * stack.z0)
    assert truth.capacitance == pytest.approx(stack.c_p0 / (1 - truth.strain) ** 1.85)


def test_the_field_energy_is_what_the_terminal_delivered_less_the_r_s_loss():
    # blocked (C_p constant: no electromechanical work), 6 ms of charging at 8 A to ~11 mJ
    bench = StackFlybackBench(StackFlybackBenchConfig(mechanics='blocked', **QUIET))
    r_s = StackParameters().r_s
    power = []
    for _ in range(6):
        out = bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=8.0), 20, 0.0)
        power.append((out.voltage - r_s * out.current) * out.current)  # v_p i_DE, W (stack Eq. 12)
    # the truth is the state at the last sample: the energy delivered before it, less the
    # leakage through R_p (tau_p = 24 s: 2.5e-4 of it over 6 ms)
    delivered = float(np.sum(np.concatenate(power)[:-1])) / bench.sample_rate
    assert out.truth.energy == pytest.approx(delivered, rel=1e-3)
    assert out.truth.energy < delivered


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
    (dict(seed=-2), 'seed must be an integer >= 0'),
    (dict(substeps=0), 'substeps must be an integer >= 1'),
    (dict(initial_voltage=4000.0), 'above the cut-off max_energy'),
    (dict(stack=None), 'stack must be a StackParameters'),
])
def test_bad_bench_config_raises_with_a_clear_message(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        StackFlybackBenchConfig(**kwargs)


def test_bad_block_arguments_raise():
    bench = StackFlybackBench()
    with pytest.raises(BenchModelError, match='n_samples must be an integer >= 1, got 0'):
        bench.simulate_block(Command(), 0, 0.0)
    with pytest.raises(BenchModelError, match='load_force must be finite'):
        bench.simulate_block(Command(), 1, float('nan'))


# -- mechanics: blocked (Fig. 8 / 13) and position-controlled drive (Fig. 14) ---------------

def test_default_mechanics_is_free_and_the_load_acts():
    assert StackFlybackBenchConfig().mechanics == 'free'
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET, initial_voltage=2000.0))
    assert not bench.held
    out = bench.simulate_block(Command(mode=MODE_VOLTAGE, voltage=2000.0), 2000, 1.0)
    assert out.truth.force == 1.0 and out.truth.strain < static_strain_at_voltage(2000.0)


def test_blocked_bench_holds_the_strain_and_reads_the_blocking_force():
    config = StackFlybackBenchConfig(**QUIET, mechanics='blocked')
    bench = StackFlybackBench(config)
    command = Command(mode=MODE_VOLTAGE, voltage=2000.0)
    for _ in range(60):  # 60 ms: charged within 7 ms, the Maxwell spring is never stretched
        truth = bench.simulate_block(command, 20, 3.0).truth  # the load input has no effect
    assert truth.strain == 0.0 and truth.capacitance == StackParameters().c_p0
    assert 1970.0 < truth.voltage_p < 2017.0  # the 30 V hysteresis band, one packet above
    # blocking force F = 2 U / z_0 (stack Eq. 4, 21 at eps = 0): 2.5 N at 12 mJ
    assert truth.force == pytest.approx(2.0 * truth.energy / StackParameters().z0, rel=1e-9)


def test_blocked_bench_at_a_held_strain_subtracts_the_elastic_tension():
    drive = DriveConfig(step_strains=(0.01,))
    bench = StackFlybackBench(StackFlybackBenchConfig(**QUIET, mechanics='blocked',
                                                      drive=drive, initial_voltage=2000.0))
    truth = bench.simulate_block(Command(mode=MODE_POWER, power=0), 20, 0.0).truth
    stack = StackParameters()
    area = stack.area0 / 0.99  # A(eps), stack Eq. (21)
    sigma = 2.0 * truth.energy / stack.volume - float(elastic_tension(0.01, stack))
    assert truth.strain == pytest.approx(0.01, abs=1e-12)
    assert truth.force == pytest.approx(sigma * area, rel=1e-6)
    # started at rest there, charged to 2 kV (less 1 ms of leakage, tau_p = 24 s)
    assert truth.voltage_p == pytest.approx(2000.0, rel=1e-4)


def test_position_drive_steps_the_strain_at_its_time_and_the_force_drops():
    drive = DriveConfig(step_times=(0.0, 0.02), step_strains=(0.0, 0.01), time_constant=1e-3)
    bench = StackFlybackBench(StackFlybackBenchConfig(
        **QUIET, mechanics='position', drive=drive, initial_voltage=2000.0))
    strains, forces = [], []
    for _ in range(60):  # blocks of 1 ms
        truth = bench.simulate_block(Command(mode=MODE_POWER, power=0), 20, 0.0).truth
        strains.append(truth.strain)
        forces.append(truth.force)
    assert strains[19] == 0.0 and strains[20] > 0.0  # the block holding t = 20 ms moves
    assert strains[-1] == pytest.approx(0.01, abs=1e-6)
    # 1 % compression costs sigma_elast(1 %) A(1 %) = 1.59 N of the 2.5 N (stack Eq. 3, 21)
    assert forces[19] == pytest.approx(2.5, rel=2e-3)
    assert forces[-1] == pytest.approx(forces[19] - 1.59, abs=0.05)


def test_blocked_and_one_step_position_benches_are_the_same_model():
    drive = DriveConfig(step_strains=(0.005,))
    runs = []
    for mechanics in ('blocked', 'position'):
        bench = StackFlybackBench(StackFlybackBenchConfig(mechanics=mechanics, drive=drive,
                                                          seed=4))
        runs.append([bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=8.0),
                                          5, 0.0).truth.force for _ in range(40)])
    assert runs[0] == runs[1]  # exact: both are the held integrator on the same drive


@pytest.mark.parametrize(('kwargs', 'match'), [
    (dict(mechanics='clamped'), 'mechanics must be one of free, blocked, position'),
    (dict(mechanics='blocked', drive=DriveConfig(step_times=(0.0, 0.1),
                                                 step_strains=(0.0, 0.01))),
     'mechanics blocked holds one strain'),
    (dict(drive=None), 'drive must be a DriveConfig'),
])
def test_bad_mechanics_config_raises_with_a_clear_message(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        StackFlybackBenchConfig(**kwargs)


def test_make_bench_model_passes_the_mechanics_options_through():
    blocked = make_bench_model('stack', 'flyback', sample_rate=20000.0, seed=0,
                               options=ModelOptions(mechanics='blocked', blocked_strain=0.002))
    assert blocked.config.mechanics == 'blocked'
    assert blocked.state[0] == 0.002
    position = make_bench_model(
        'stack', 'flyback', sample_rate=20000.0, seed=0,
        options=ModelOptions(mechanics='position', drive_step_times=[0.0, 0.03],
                             drive_step_strains=[0.0, 0.01], drive_time_constant=2e-3))
    assert position.config.drive == DriveConfig(step_times=(0.0, 0.03),
                                                step_strains=(0.0, 0.01), time_constant=2e-3)
    with pytest.raises(BenchModelError, match='simulated for stack/flyback only'):
        make_bench_model('tube', 'hva', sample_rate=1024.0, seed=0,
                         options=ModelOptions(mechanics='blocked'))
