"""The series-RC reference load against its closed-form response."""

from de_node_common.codes import MODE_POWER
import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import Command
from de_hw_sim.rc_load import rc_step_current
from de_hw_sim.rc_load import RcLoadBench
from de_hw_sim.rc_load import RcLoadConfig

CONFIG = RcLoadConfig(resistance=10e6, capacitance=100e-9, sample_rate=1024.0)


def run_blocks(bench, sizes, voltage):
    out = [bench.simulate_block(Command(voltage=voltage), n, 0.0) for n in sizes]
    return np.concatenate([o.current for o in out]), out


@pytest.mark.parametrize('block_size', [1, 7, 32, 1024])
def test_current_matches_step_response_for_any_block_size(block_size):
    n_total = 4096
    sizes = [block_size] * (n_total // block_size)
    current, _ = run_blocks(RcLoadBench(CONFIG), sizes, 100.0)
    t = np.arange(len(current)) / CONFIG.sample_rate
    expected = rc_step_current(t, 0.0, 100.0, CONFIG)
    np.testing.assert_allclose(current, expected, rtol=1e-12, atol=0.0)


def test_current_keeps_relative_precision_deep_into_the_decay():
    fast = RcLoadConfig(resistance=1e3, capacitance=1e-6, sample_rate=1024.0)  # tau = 1 ms
    current, _ = run_blocks(RcLoadBench(fast), [8] * 4, 10.0)
    t = np.arange(len(current)) / fast.sample_rate
    np.testing.assert_allclose(current, rc_step_current(t, 0.0, 10.0, fast), rtol=1e-12)
    assert current[-1] > 0.0


def test_truth_reports_charge_and_energy_at_the_last_sample():
    bench = RcLoadBench(CONFIG)
    current, out = run_blocks(bench, [1024], 100.0)
    truth = out[0].truth
    v_last = 100.0 * (1.0 - np.exp(-1023 / 1024.0))  # tau = 1 s, sample 1023
    assert truth.voltage_p == pytest.approx(v_last, rel=1e-12)
    assert np.all(out[0].voltage == 100.0)
    # charge and energy are what the source delivered up to the last sample (trapezoid
    # integrals of the current samples): q = int i dt, U = int (u i - R i^2) dt
    dt = 1.0 / CONFIG.sample_rate
    power = 100.0 * current - CONFIG.resistance * current * current
    assert truth.charge == pytest.approx(np.sum(current[:-1] + current[1:]) * dt / 2, rel=1e-6)
    assert truth.energy == pytest.approx(np.sum(power[:-1] + power[1:]) * dt / 2, rel=1e-5)


def test_power_commands_are_refused():
    with pytest.raises(BenchModelError, match='VOLTAGE commands only'):
        RcLoadBench(CONFIG).simulate_block(Command(mode=MODE_POWER, power=1), 4, 0.0)


@pytest.mark.parametrize('field, value', [('resistance', 0.0), ('capacitance', -1e-9),
                                          ('sample_rate', float('nan'))])
def test_bad_config_is_refused_with_the_field_name(field, value):
    with pytest.raises(BenchModelError, match=field):
        RcLoadConfig(**{field: value})


@pytest.mark.parametrize('kwargs, match', [
    ({'mode': 3}, 'mode'), ({'voltage': float('nan')}, 'voltage'), ({'power': 2}, 'power'),
    ({'peak_current': -1.0}, 'peak_current')])
def test_bad_commands_are_refused(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        Command(**kwargs)
