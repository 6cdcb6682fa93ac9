"""Tests of the high-voltage amplifier, the probe phase and the monitors (no ROS)."""

import math

import numpy as np
import pytest

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.hva import CURRENT_MONITOR
from de_hw_sim.hva import HighVoltageAmplifier
from de_hw_sim.hva import HvaConfig
from de_hw_sim.hva import Monitor
from de_hw_sim.hva import MonitorConfig
from de_hw_sim.hva import probe_phase
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube import TubePort

FS = 1024.0
C_TUBE = 0.62e-9


def test_probe_passes_nearly_unattenuated():
    hva = HighVoltageAmplifier(HvaConfig(), FS)
    h = hva.response(32.0)
    assert abs(h) > 0.9998
    assert math.degrees(math.atan2(h.imag, h.real)) == pytest.approx(-0.92, abs=0.01)


def test_probe_phase_is_continuous_across_blocks():
    whole = probe_phase(0, 64, FS, 32.0)
    split = np.concatenate([probe_phase(0, 20, FS, 32.0), probe_phase(20, 44, FS, 32.0)])
    np.testing.assert_array_equal(whole, split)  # exact: each phase from its own index alike
    # Far into a run the phase keeps full precision (computed from the index).
    late = probe_phase(10**12, 4, FS, 32.0)
    np.testing.assert_allclose(late, 2.0 * math.pi * 32.0 * np.arange(4) / FS, atol=1e-12)


def test_output_is_command_plus_probe_when_no_limit_acts():
    hva = HighVoltageAmplifier(HvaConfig(), FS)
    phase = probe_phase(0, 32, FS, 32.0)
    out = hva.drive(0.0, 100.0, phase, 32.0, C_TUBE)   # settle at 0 V first
    out = hva.drive(1500.0, 100.0, probe_phase(32, 32, FS, 32.0), 32.0, C_TUBE)
    assert not out.limited.any()
    np.testing.assert_allclose(out.voltage, 1500.0 + out.probe)
    assert np.max(np.abs(out.probe)) == pytest.approx(100.0, rel=1e-3)


def test_a_step_inside_a_block_or_from_the_last_block_is_limited():
    cfg = HvaConfig()
    hva = HighVoltageAmplifier(cfg, FS)
    step = hva.max_step(C_TUBE)
    hva.drive(0.0, 0.0, np.zeros(4), 32.0, C_TUBE)
    # from the last block's 0 V to 2 kV: limited at the first sample
    out = hva.drive(2000.0, 0.0, np.zeros(4), 32.0, C_TUBE)
    assert out.limited[0] and out.voltage[0] == pytest.approx(step)
    # a probe whose sample-to-sample change exceeds the limit inside the block
    big = 1.1 * step / 2.0  # a +-amplitude square of the probe: jumps of 1.1 step
    phase = np.array([0.5, 0.5, -0.5, -0.5]) * math.pi
    out = hva.drive(2000.0, big, phase, 1.0, C_TUBE)
    assert not out.limited[0] and out.limited[2]
    assert out.voltage[2] == pytest.approx(out.voltage[1] - step)


def test_a_settled_blocks_shared_flags_cannot_be_written():
    hva = HighVoltageAmplifier(HvaConfig(), FS)
    out = hva.drive(0.0, 100.0, probe_phase(0, 32, FS, 32.0), 32.0, C_TUBE)
    assert not out.limited.any() and not out.slope.any()
    with pytest.raises(ValueError, match='read-only'):
        out.limited[0] = True
    again = hva.drive(0.0, 100.0, probe_phase(32, 32, FS, 32.0), 32.0, C_TUBE)
    assert not again.limited.any() and not again.slope.any()


def test_output_is_clipped_to_range():
    hva = HighVoltageAmplifier(HvaConfig(voltage_max=2.0e3, current_limit=1.0), FS)
    out = hva.drive(1980.0, 100.0, probe_phase(0, 64, FS, 32.0), 32.0, C_TUBE)
    assert out.voltage.max() == pytest.approx(2.0e3)
    assert out.limited.any()
    assert out.voltage.min() < 1900.0


def test_current_limit_ramps_a_capacitive_load():
    cfg = HvaConfig(current_limit=1.0e-3)
    hva = HighVoltageAmplifier(cfg, FS)
    out = hva.drive(2000.0, 0.0, np.zeros(4), 32.0, C_TUBE)
    step = cfg.current_limit / C_TUBE / FS  # V per sample at 1 mA
    assert out.voltage[0] == pytest.approx(step)
    assert out.limited[0] and not out.limited[1]
    assert out.voltage[-1] == pytest.approx(2000.0)
    port = TubePort(TubeConfig())
    i = port.current(out.actuation, out.slope, out.probe, out.probe_quadrature, 32.0,
                     np.full(4, C_TUBE), np.zeros(4))
    assert i[0] == pytest.approx(cfg.current_limit, rel=1e-3)


def test_slew_limit_acts_when_it_is_the_tighter_one():
    hva = HighVoltageAmplifier(HvaConfig(slew_rate=1.0e5, current_limit=1.0), FS)
    out = hva.drive(500.0, 0.0, np.zeros(8), 32.0, C_TUBE)
    np.testing.assert_allclose(np.diff(out.voltage[:5]), 1.0e5 / FS)
    np.testing.assert_allclose(out.slope[:5], 1.0e5)


def test_monitor_noise_and_quantisation():
    rng = np.random.default_rng(7)
    monitor = Monitor(CURRENT_MONITOR)
    clean = np.full(20000, 3.0e-6)
    measured = monitor.measure(clean, rng)
    noise = np.std(measured - clean)
    assert noise == pytest.approx(CURRENT_MONITOR.total_noise_rms, rel=0.05)
    assert 5.0e-9 <= noise <= 10.0e-9  # the notes' per-sample budget
    lsb = CURRENT_MONITOR.lsb
    np.testing.assert_allclose(measured / lsb, np.round(measured / lsb), atol=1e-6)
    assert monitor.measure(np.array([1.0]), rng)[0] == pytest.approx(200e-6, rel=1e-3)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'bandwidth': 0.0}, 'HvaConfig.bandwidth must be finite and > 0'),
    ({'current_limit': -1.0}, 'HvaConfig.current_limit must be finite and > 0'),
    ({'voltage_min': 10.0, 'voltage_max': 5.0}, 'voltage_min must be < voltage_max'),
])
def test_bad_hva_config_is_rejected(kwargs, match):
    with pytest.raises(BenchModelError, match=match):
        HvaConfig(**kwargs)


def test_bad_monitor_config_is_rejected():
    with pytest.raises(BenchModelError, match='MonitorConfig.bits must be an integer'):
        MonitorConfig(noise_rms=1.0, full_scale=1.0, bits=3.5)
    with pytest.raises(BenchModelError, match='MonitorConfig.noise_rms'):
        MonitorConfig(noise_rms=-1.0, full_scale=1.0)
