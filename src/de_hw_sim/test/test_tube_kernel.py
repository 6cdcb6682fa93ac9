"""
The tube's compiled loops (de_hw_sim.tube_kernel) give the bits of their interpreted form and,
for the whole bench block, the samples of the readable models (TubePort, TubeModel's numpy
code) to a few ulp.

The mechanics loop, compiled or as its ``py_func``, is one text run on the same inputs, whose
one power goes through the C library's ``pow`` both ways (tube_kernel's docstring): the same
machine code on any CPU, so those tests ask for equality, not a tolerance, and the tube's
state after the bench block too (the readable bench runs the same ``py_func``). The bench
block's C, dC/dt and current take ``artanh`` from the C library where the readable models call
numpy's ``arctanh``, which numpy dispatches at run time to a SIMD kernel of its own: on x86-64
with AVX-512 it differs from the C library's in the last bit for about a fifth of the inputs
(not with AVX2 only), and C there differs by up to 3.3e-16 (relative). Those samples are held to
the tolerances stated beside them. The drive: held commands, ramps, the 32 Hz probe on a 1 kV
bias, the load from slack to 0.9 N, blocks of 1 to 64 samples, and three minutes of creep; for
the whole bench block (``bench_block``), command jumps that make the amplifier's slew limit act,
with both current samplings.
"""

import dataclasses
import math

from de_node_common import jit
from de_node_common.codes import MODE_VOLTAGE
import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube import TubeModel
from de_hw_sim.tube_bench import TubeHvaBench
from de_hw_sim.tube_bench import TubeHvaBenchConfig

FS = 1024.0
needs_numba = pytest.mark.skipif(not jit.AVAILABLE, reason=f'numba: {jit.IMPORT_ERROR}')


def drive(seed, blocks):
    """(voltage block, load) pairs: held, ramping and probed blocks of 1-64 samples."""
    rng = np.random.default_rng(seed)
    t0 = 0
    for b in range(blocks):
        n = int(rng.integers(1, 65))
        t = (t0 + np.arange(n)) / FS
        kind = b % 3
        if kind == 0:
            v = np.full(n, rng.uniform(0.0, 2000.0))
        elif kind == 1:
            v = np.linspace(rng.uniform(0.0, 2000.0), rng.uniform(0.0, 2000.0), n)
        else:
            v = 1000.0 + 100.0 * np.sin(2.0 * math.pi * 32.0 * t)
        t0 += n
        yield v, float(rng.uniform(-0.19, 0.9))


def assert_same_bits(compiled, python):
    for name in ('capacitance', 'capacitance_rate', 'displacement'):
        np.testing.assert_array_equal(getattr(compiled, name), getattr(python, name), name)


@needs_numba
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_compiled_loop_gives_the_bits_of_the_python_loop(seed):
    compiled = TubeModel(TubeConfig(), FS, compiled=True)
    python = TubeModel(TubeConfig(), FS, compiled=False)
    assert (compiled.kernel, python.kernel) == ('compiled (numba)', 'pure Python')
    for v, load in drive(seed, 600):
        assert_same_bits(compiled.advance(v, load), python.advance(v, load))
        np.testing.assert_array_equal(compiled.state, python.state)


@needs_numba
def test_minutes_of_creep_end_in_the_same_state():
    # 180 s at 1.5 kV in 32-sample blocks: the creep branch (tau of tens of s) settles
    compiled = TubeModel(TubeConfig(), FS, compiled=True)
    python = TubeModel(TubeConfig(), FS, compiled=False)
    v = np.full(32, 1500.0)
    for _ in range(int(180 * FS / 32)):
        compiled.advance(v, 0.0)
        python.advance(v, 0.0)
    np.testing.assert_array_equal(compiled.state, python.state)
    assert compiled.current_displacement > 1e-4  # it moved: 0.1 mm and more


@needs_numba
@pytest.mark.parametrize('sampling', ['instantaneous', 'mean'])
def test_the_compiled_bench_block_gives_the_samples_of_the_readable_models(sampling):
    # tube_kernel.bench_block: mechanics, C, dC/dt, the port's complex admittance and the
    # current sampling in one loop; jumps of the command make the amplifier's limits act
    config = TubeHvaBenchConfig(current_sampling=sampling)
    compiled, python = TubeHvaBench(config, compiled=True), TubeHvaBench(config, compiled=False)
    assert (compiled.kernel, python.kernel) == ('compiled (numba)', 'pure Python')
    rng = np.random.default_rng(3)
    for k in range(1500):
        volts = float(rng.uniform(0.0, 2000.0)) if k % 40 == 0 else 1000.0 + 3.0 * (k % 7)
        n, load = int(rng.integers(1, 65)), float(rng.uniform(-0.19, 0.9))
        a = compiled.simulate_block(Command(mode=MODE_VOLTAGE, voltage=volts), n, load)
        b = python.simulate_block(Command(mode=MODE_VOLTAGE, voltage=volts), n, load)
        # exact: the amplifier runs before the loop, the same numpy code on the same state
        np.testing.assert_array_equal(a.voltage, b.voltage)
        # exact: the mechanics is one text both ways (advance_block's py_func, C library pow)
        np.testing.assert_array_equal(compiled.tube.state, python.tube.state)
        np.testing.assert_array_equal(compiled.last_displacement, python.last_displacement)
        # rtol 1e-13: C = pi eps L0 l1 / artanh(rho) has one transcendental call, within a few
        # ulp (2.2e-16) on any SIMD path (measured 3.3e-16); not fed back, so nothing grows
        np.testing.assert_allclose(compiled.last_capacitance, python.last_capacitance,
                                   rtol=1e-13, atol=0.0)
        # atol 1e-16 A: the current sums terms of up to 1 mA that cancel to 0.1 nA, so its error
        # is relative to the terms, 1e-13 of 1 mA (measured 1.1e-19 A); the monitor's LSB is 6 nA
        np.testing.assert_allclose(compiled.last_current, python.last_current,
                                   rtol=1e-13, atol=1e-16)
        # atol one LSB: the monitor rounds the current above to 6.1 nA steps, so a true current
        # 1e-19 A apart can read one step apart at a step's edge
        np.testing.assert_allclose(a.current, b.current, rtol=0.0,
                                   atol=config.current_monitor.lsb)
        # the truth from C, v_p and the current above: rtol 1e-13 as for C (measured 4.5e-16);
        # force is NaN on this bench (compared as arrays, NaN equals NaN)
        np.testing.assert_allclose(dataclasses.astuple(a.truth), dataclasses.astuple(b.truth),
                                   rtol=1e-13, atol=0.0)


def test_a_slack_load_is_refused_by_either_loop_and_moves_nothing():
    for compiled in ((False, True) if jit.AVAILABLE else (False,)):
        model = TubeModel(TubeConfig(), FS, compiled=compiled)
        before = model.state.copy()
        with pytest.raises(BenchModelError, match='slack'):
            model.advance(np.full(8, 1000.0), -1.0)
        np.testing.assert_array_equal(model.state, before)
        bench = TubeHvaBench(compiled=compiled)
        with pytest.raises(BenchModelError):
            bench.simulate_block(Command(mode=MODE_VOLTAGE, voltage=1000.0), 8, -1.0)
        assert bench.next_index == 0


@pytest.mark.skipif(jit.AVAILABLE, reason='numba is installed here')
def test_without_numba_the_compiled_loop_is_refused_by_name():  # pragma: no cover
    with pytest.raises(BenchModelError, match='needs numba'):
        TubeModel(TubeConfig(), FS, compiled=True)
