"""
The stack bench's kernel (de_hw_sim.stack_kernel) gives the samples of the readable models.

The reference below is the bench's sample loop written with the readable classes
(:class:`~de_hw_sim.flyback.FlybackConverter` driving :class:`~de_hw_sim.stack.StackIntegrator`
or :class:`~de_hw_sim.stack.HeldStackIntegrator`, stack Eq. 12 for the terminal voltage, the
same noise generators). The kernel runs the same operations in the same order, so on one
machine the two agree to the last bit; the tests hold them to 1e-12 (a compiler may round a
last bit differently) over a Fig. 8-like drive: three-point control of the field energy to
6.75 / 18.75 / 12 mJ at 8 A, in 1-sample and 20-sample blocks, free, blocked and loaded.
"""

import math

from de_node_common import jit
from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.flyback import FlybackConverter
from de_hw_sim.flyback import FlybackError
from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack import HeldStackIntegrator
from de_hw_sim.stack import StackIntegrator
from de_hw_sim.stack import StackModelError
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_models.stack import capacitance
from de_models.stack import StackParameters
from de_models.stack import static_strain_at_voltage

RTOL = 1e-12
TRUTH_FIELDS = ('displacement', 'strain', 'force', 'capacitance', 'charge', 'energy',
                'voltage_p')


class ReferenceBench:
    """The stack bench's per-sample loop with the readable model classes (module doc)."""

    def __init__(self, config: StackFlybackBenchConfig) -> None:
        self.config = cfg = config
        self.dt = 1.0 / cfg.sample_rate
        substeps = max(cfg.substeps, math.ceil(self.dt / cfg.max_step - 1e-9))
        self.held = cfg.mechanics != 'free'
        if self.held:
            eps0 = cfg.drive.reference(0.0)
            q0 = float(capacitance(eps0, cfg.stack)) * cfg.initial_voltage
            self.stack = HeldStackIntegrator(cfg.stack, cfg.drive, self.dt, substeps=substeps,
                                             charge=q0)
        else:
            eps0 = 0.0
            if cfg.initial_voltage > 0.0:
                eps0 = static_strain_at_voltage(cfg.initial_voltage, 0.0, cfg.stack)
            q0 = float(capacitance(eps0, cfg.stack)) * cfg.initial_voltage
            self.stack = StackIntegrator(cfg.stack, self.dt, substeps=substeps,
                                         state=np.array([eps0, 0.0, 0.0, q0]))
        self.converter = FlybackConverter(cfg.flyback, cfg.stack.r_s, cfg.stack.c_p0)
        signal_seed, sensor_seed = np.random.SeedSequence(cfg.seed).spawn(2)
        self.signal_rng = np.random.default_rng(signal_seed)
        self.sensor_rng = np.random.default_rng(sensor_seed)

    def simulate_block(self, command: Command, n: int, load_force: float):
        """(v_DE (V), i_DE (A) per sample, the truth's fields at the last sample)."""
        cfg, stack, dt = self.config, self.stack, self.dt
        v_out, i_out = np.empty(n), np.empty(n)
        cell = load_force
        for j in range(n):
            eps, q0, c_p = stack.eps, stack.q, stack.capacitance()  # stack Eq. (7)
            if j == n - 1:
                eps_last, q_last, c_last = eps, q0, c_p
                if self.held:
                    cell = stack.load_force()
            i = self.converter.sample(dt, q0, c_p, command.mode, command.power,
                                      command.voltage, command.peak_current) * (1.0 / dt)
            stack.step(i, load_force)
            i_out[j] = i
            v_out[j] = 0.5 * (q0 + stack.q) / c_p + cfg.stack.r_s * i  # stack Eq. (12)
        if cfg.voltage_noise > 0.0 or cfg.current_noise > 0.0:
            noise = self.signal_rng.standard_normal((n, 2))
            v_out += cfg.voltage_noise * noise[:, 0]
            i_out += cfg.current_noise * noise[:, 1]
        sensor = self.sensor_rng.standard_normal(2)
        z0 = cfg.stack.z0
        displacement = float(eps_last * z0 + cfg.displacement_noise * sensor[0])
        truth = (displacement, displacement / z0, float(cell + cfg.force_noise * sensor[1]),
                 c_last, q_last, 0.5 * q_last * q_last / c_last, q_last / c_last)
        return v_out, i_out, truth


def _fig8_drive(bench, block: int, load_force: float, steps_ms=(40.0, 40.0, 40.0)):
    """
    Three-point control of the true field energy to 6.75 / 18.75 / 12 mJ (+-0.1 mJ, 8 A).

    Returns the voltage and current streams and the truth after every block.
    """
    volts, amps, truths = [], [], []
    energy = 0.0
    for setpoint, duration in zip((6.75e-3, 18.75e-3, 12.0e-3), steps_ms):
        for _ in range(int(round(duration * 1e-3 * 20000.0 / block))):
            error = setpoint - energy
            power = 1 if error > 1e-4 else -1 if error < -1e-4 else 0
            out = bench.simulate_block(Command(mode=MODE_POWER, power=power, peak_current=8.0),
                                       block, load_force)
            if isinstance(bench, ReferenceBench):
                v, i, truth = out
            else:
                v, i = out.voltage, out.current
                truth = tuple(getattr(out.truth, name) for name in TRUTH_FIELDS)
            volts.append(v)
            amps.append(i)
            truths.append(truth)
            energy = truth[5]
    return np.concatenate(volts), np.concatenate(amps), np.array(truths)


MECHANICS = {
    'free': dict(),
    'blocked': dict(mechanics='blocked', drive=DriveConfig((0.0,), (0.0,))),
    'loaded': dict(),  # free, under a 2 N tensile load (Fig. 7)
    'position': dict(mechanics='position',
                     drive=DriveConfig((0.0, 0.02, 0.04), (0.0, 0.01, -0.005))),
}


@pytest.mark.parametrize('block', [1, 20])
@pytest.mark.parametrize('mechanics', sorted(MECHANICS))
def test_the_kernel_gives_the_samples_of_the_readable_models(mechanics, block):
    config = StackFlybackBenchConfig(seed=5, **MECHANICS[mechanics])
    load = 2.0 if mechanics == 'loaded' else 0.0
    bench = StackFlybackBench(config)
    v, i, truth = _fig8_drive(bench, block, load)
    v_ref, i_ref, truth_ref = _fig8_drive(ReferenceBench(config), block, load)
    assert truth_ref[:, 5].max() > 18.0e-3  # the drive reached its highest step
    np.testing.assert_allclose(v, v_ref, rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(i, i_ref, rtol=RTOL, atol=0.0)
    np.testing.assert_allclose(truth, truth_ref, rtol=RTOL, atol=0.0)


def test_the_protection_and_the_counters_follow_the_readable_converter():
    # a tensile load rising from 10 to 40 N at the cut-off voltage (test_overvoltage_protection)
    # in VOLTAGE mode: packets, the hysteresis, the cut-off and the protection all act
    config = StackFlybackBenchConfig(seed=2)
    bench, reference = StackFlybackBench(config), ReferenceBench(config)
    command = Command(mode=MODE_VOLTAGE, voltage=2990.0)
    for k in range(120):
        load = 10.0 if k < 60 else 40.0
        out = bench.simulate_block(command, 20, load)
        v_ref, i_ref, truth_ref = reference.simulate_block(command, 20, load)
        np.testing.assert_allclose(out.voltage, v_ref, rtol=RTOL, atol=0.0)
        np.testing.assert_allclose(out.current, i_ref, rtol=RTOL, atol=0.0)
    converter = reference.converter
    assert converter.protection_events >= 1
    assert bench.protection_events == converter.protection_events
    assert bench.packets == converter.packets
    assert bench.protection_energy == pytest.approx(converter.protection_energy, rel=RTOL)
    np.testing.assert_allclose(bench.state, reference.stack.state, rtol=RTOL, atol=0.0)


@pytest.mark.parametrize('block', [1, 20])
def test_the_rated_envelope_follows_the_readable_converter(block):
    # charged under -150 N (C_p 1.6 C_p0) to the rated charge, then released at
    # once, in POWER +1 at 8 A: the readable converter, the compiled kernel and its py_func
    # stop at the same rated charge and give the same samples (the compiled and py_func to
    # the bit)
    config = StackFlybackBenchConfig(seed=4)
    reference = ReferenceBench(config)
    benches = [StackFlybackBench(config, compiled=False)]
    if jit.AVAILABLE:
        benches.append(StackFlybackBench(config, compiled=True))
    command = Command(mode=MODE_POWER, power=1, peak_current=8.0)
    rated = config.flyback.rated_charge(config.stack.c_p0)
    charges, energies = [], []
    for k in range(1600 // block):
        load = -150.0 if k * block < 1000 else 0.0
        outs = [b.simulate_block(command, block, load) for b in benches]
        v_ref, i_ref, truth_ref = reference.simulate_block(command, block, load)
        for out in outs:
            np.testing.assert_allclose(out.voltage, v_ref, rtol=RTOL, atol=0.0)
            np.testing.assert_allclose(out.current, i_ref, rtol=RTOL, atol=0.0)
            truth = [getattr(out.truth, name) for name in TRUTH_FIELDS]
            np.testing.assert_allclose(truth, truth_ref, rtol=RTOL, atol=0.0)
        for a in outs[1:]:
            np.testing.assert_array_equal(a.voltage, outs[0].voltage)
            np.testing.assert_array_equal(a.current, outs[0].current)
        charges.append(truth_ref[4])
        energies.append(truth_ref[5])
    assert max(charges) <= rated * (1.0 + 1e-9)
    assert charges[1000 // block - 1] == pytest.approx(rated, rel=1e-3)  # it got there
    assert max(energies) <= config.flyback.max_energy  # released: 24.8 mJ at most
    assert reference.converter.protection_events == 0
    for b in benches:
        assert b.packets == reference.converter.packets
        np.testing.assert_allclose(b.state, reference.stack.state, rtol=RTOL, atol=0.0)


@pytest.mark.parametrize('compiled', [False, True] if jit.AVAILABLE else [False])
def test_blocks_of_any_length_draw_the_noise_streams_of_the_readable_loop(compiled):
    # blocks shorter and longer than the 1024 pairs drawn ahead, so that both noise streams
    # are topped up inside and across blocks; POWER charging then holding at 8 A
    config = StackFlybackBenchConfig(seed=3)
    bench = StackFlybackBench(config, compiled=compiled)
    reference = ReferenceBench(config)
    for k, n in enumerate([1, 1500, 3, 1024, 1, 2100, 7, 1023, 1, 1]):
        command = Command(mode=MODE_POWER, power=1 if k < 2 else 0, peak_current=8.0)
        out = bench.simulate_block(command, n, 0.0)
        v_ref, i_ref, truth_ref = reference.simulate_block(command, n, 0.0)
        np.testing.assert_allclose(out.voltage, v_ref, rtol=RTOL, atol=0.0)
        np.testing.assert_allclose(out.current, i_ref, rtol=RTOL, atol=0.0)
        truth = [getattr(out.truth, name) for name in TRUTH_FIELDS]
        np.testing.assert_allclose(truth, truth_ref, rtol=RTOL, atol=0.0)
    assert bench.sample_index == 5661 and bench.energy > 1e-3  # it charged


@pytest.mark.parametrize('compiled', [False, True] if jit.AVAILABLE else [False])
def test_a_refused_block_moves_nothing_and_a_numpy_count_is_taken(compiled):
    bench = StackFlybackBench(StackFlybackBenchConfig(), compiled=compiled)
    for n, load in ((0, 0.0), (3, 60.0), (3, math.inf), (3, math.nan)):
        with pytest.raises(BenchModelError, match='n_samples must be|load_force must be'):
            bench.simulate_block(Command(voltage=1000.0), n, load)
    assert bench.sample_index == 0 and bench.packets == 0
    out = bench.simulate_block(Command(voltage=1000.0), np.int64(3), 50.0)
    assert out.voltage.shape == out.current.shape == (3,) and bench.sample_index == 3


@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
def test_compiled_and_pure_python_kernels_agree_bit_for_bit():
    config = StackFlybackBenchConfig(seed=9, initial_voltage=1000.0)
    compiled = StackFlybackBench(config, compiled=True)
    python = StackFlybackBench(config, compiled=False)
    assert (compiled.kernel, python.kernel) == ('compiled (numba)', 'pure Python')
    out_c = _fig8_drive(compiled, 5, -20.0, steps_ms=(5.0, 5.0, 5.0))
    out_p = _fig8_drive(python, 5, -20.0, steps_ms=(5.0, 5.0, 5.0))
    for a, b in zip(out_c, out_p):  # exact: one text, compiled or py_func, the same libm calls
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize('compiled', [False, True] if jit.AVAILABLE else [False])
def test_the_kernel_raises_the_models_errors(compiled):
    bench = StackFlybackBench(StackFlybackBenchConfig(), compiled=compiled)
    with pytest.raises(FlybackError, match='exceeds FlybackConfig.max_peak_current 10.0 A'):
        bench.simulate_block(Command(mode=MODE_POWER, power=1, peak_current=12.0), 5, 0.0)
    assert bench.sample_index == 0 and bench.packets == 0  # nothing moved
    # a stack far softer than Table 1's: -1000 N compresses it beyond the model's range
    soft = StackFlybackBench(StackFlybackBenchConfig(stack=StackParameters(youngs_modulus=1.0e5)),
                             compiled=compiled)
    with pytest.raises(StackModelError, match='left the model range'):
        for _ in range(200):
            soft.simulate_block(Command(), 20, -1000.0)


HELPER = 'from de_node_common.jit import register_jitable\n\n\n@register_jitable\ndef gain():\n    return {}\n'
KERNEL = ('import helper\nfrom de_models.compiled import cache_depends_on\n'
          'from de_node_common.jit import njit\n\n\n@njit(cache=True)\ndef run():\n'
          '    return helper.gain()\n\n\ncache_depends_on(run, helper)\n')


@pytest.mark.skipif(not jit.AVAILABLE, reason='needs numba (no cache without it)')
def test_a_cached_kernel_is_compiled_anew_when_a_helper_it_inlines_changes(tmp_path):
    import os
    import subprocess
    import sys

    (tmp_path / 'kernel.py').write_text(KERNEL)
    env = {**os.environ, 'NUMBA_CACHE_DIR': str(tmp_path / 'cache'),
           'PYTHONPATH': os.pathsep.join([str(tmp_path), os.environ.get('PYTHONPATH', '')])}
    probe = ('import kernel; print(kernel.run(), sum(kernel.run.stats.cache_hits.values()))')

    def run(value):
        helper = tmp_path / 'helper.py'
        helper.write_text(HELPER.format(value))
        os.utime(helper, (1.0e9 + value, 1.0e9 + value))  # an edit: a new stamp, one per text
        out = subprocess.run([sys.executable, '-c', probe], env=env, check=True, text=True,
                             capture_output=True, timeout=120).stdout.split()
        return int(out[0]), int(out[1])

    assert run(1) == (1, 0)  # compiled, saved
    assert run(1) == (1, 1)  # read from the cache
    assert run(2) == (2, 0)  # the helper changed: compiled anew, not the stale machine code
