"""
The tube's compiled loops (de_hw_sim.tube_kernel) give the bits of their interpreted form and,
for the whole bench block, of the readable models (TubePort, TubeModel's numpy code).

Both run the same operations in the same order on the same machine, the one power through the
C library's ``pow`` in both (tube_kernel's docstring), so the tests ask for equality, not a
tolerance: a result the compiled loop changed in a last bit could change a printed digit of
``./de reproduce`` only by luck, and is refused here first. The drive: held commands, ramps,
the 32 Hz probe on a 1 kV bias, the load from slack to 0.9 N, blocks of 1 to 64 samples, and
three minutes of creep; for the whole bench block (``bench_block``), command jumps that make
the amplifier's slew limit act, with both current samplings. The bit equality also needs
numpy's ``arctanh`` to be the C library's (it is on x86-64 without AVX-512, this project's
machines); elsewhere the tests would say so.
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
        np.testing.assert_array_equal(a.voltage, b.voltage)
        np.testing.assert_array_equal(a.current, b.current)
        np.testing.assert_array_equal(compiled.last_current, python.last_current)
        np.testing.assert_array_equal(compiled.last_capacitance, python.last_capacitance)
        np.testing.assert_array_equal(compiled.tube.state, python.tube.state)
        # (force is NaN on this bench: compared as arrays, NaN equals NaN)
        np.testing.assert_array_equal(dataclasses.astuple(a.truth), dataclasses.astuple(b.truth))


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
