"""Tests of the tube transducer model (no ROS): capacitance, statics, dynamics, port."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.tube import EPSILON_0
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube import TubeModel
from de_hw_sim.tube import TubePort

FS = 1024.0


def _offset_sine(frequency: float, t: np.ndarray) -> np.ndarray:
    """0-2 kV sine starting at 0 V, V."""
    return 1000.0 * (1.0 - np.cos(2.0 * math.pi * frequency * t))


def _run(model: TubeModel, voltage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True C and z of a run from rest."""
    model.state = model.rest_state()
    trace = model.advance(voltage, 0.0)
    return trace.capacitance, trace.displacement


def test_rest_capacitance_matches_eq6():
    model = TubeModel(TubeConfig(), FS)
    r, t, h = 7.5e-3, 0.254e-3, 80e-3
    eq6 = 2.0 * math.pi * EPSILON_0 * 4.7 * h / math.log((r + t / 2) / (r - t / 2))
    assert model.rest_capacitance == pytest.approx(eq6, rel=1e-12)
    assert model.rest_capacitance == pytest.approx(0.62e-9, rel=0.01)


def test_rest_state_is_in_equilibrium_under_the_weight():
    model = TubeModel(TubeConfig(), FS)
    np.testing.assert_allclose(model.derivatives(model.rest_state(), 0.0, 0.0), 0.0, atol=1e-12)


def test_static_displacement_at_2kv_is_in_the_papers_class():
    model = TubeModel(TubeConfig(), FS)
    z = [float(model.displacement(model.static_state(v)[0])) for v in (0.0, 1e3, 2e3)]
    assert z[0] == pytest.approx(0.0, abs=1e-12)
    # Paper: 0.2-0.6 mm references reached with 0-2 kV.
    assert 0.4e-3 < z[2] < 0.7e-3
    # Maxwell stress goes with v^2: 1 kV gives about a quarter of 2 kV.
    assert z[1] / z[2] == pytest.approx(0.25, abs=0.03)


def test_capacitance_grows_by_a_few_percent_at_2kv():
    model = TubeModel(TubeConfig(), FS)
    s = model.static_state(2e3)
    rise = float(model.capacitance(s[0], s[1])) / model.rest_capacitance - 1.0
    assert 0.01 < rise < 0.05


def test_integrator_matches_a_tight_ode_solution():
    model = TubeModel(TubeConfig(), FS)
    t = np.arange(int(4.0 * FS)) / FS
    v = _offset_sine(0.5, t)
    model.state = model.rest_state()
    z = model.advance(v, 0.0).displacement

    def rhs(time, x):
        # The voltage is held over each sample, as in the integrator.
        k = min(int(time * FS + 1e-9), len(v) - 1)
        return model.derivatives(x, v[k], 0.0)

    ref = solve_ivp(rhs, (0.0, t[-1]), model.rest_state(), t_eval=t, method='LSODA',
                    rtol=1e-10, atol=1e-13, max_step=1.0 / FS)
    z_ref = model.displacement(ref.y[0])
    assert np.max(np.abs(z - z_ref)) < 0.005 * np.ptp(z_ref)


def test_fast_loop_equals_the_reference_step():
    model = TubeModel(TubeConfig(), FS)
    rng = np.random.default_rng(3)
    v = rng.uniform(0.0, 2e3, 50)
    x = model.rest_state()
    for vk in v:
        x = model.step(x, vk, 0.05)
    model.advance(v, 0.05)
    np.testing.assert_allclose(model.state, x, rtol=1e-13)


def test_trace_capacitance_and_rate_follow_the_trajectory():
    model = TubeModel(TubeConfig(), FS)
    v = _offset_sine(2.0, np.arange(256) / FS)
    trace = model.advance(v, 0.0)
    model.state = model.rest_state()
    axial, hoop = [], []
    x = model.rest_state()
    for vk in v:
        axial.append(x[0])
        hoop.append(x[1])
        x = model.step(x, vk, 0.0)
    # C of the trace is tube Eq. (6)-(7) of the states it passed through
    np.testing.assert_allclose(trace.capacitance, model.capacitance(axial, hoop), rtol=1e-12)
    # dC/dt is the chain rule of tube Eq. (7): the central difference of C agrees with it
    central = (trace.capacitance[2:] - trace.capacitance[:-2]) * (FS / 2.0)
    rate = trace.capacitance_rate[1:-1]
    assert np.max(np.abs(central - rate)) < 0.02 * np.max(np.abs(rate))
    # the capacitance the HVA's current limit sees is that of the held state
    model.advance(v, 0.0)
    assert model.current_capacitance == pytest.approx(
        float(model.capacitance(model.state[0], model.state[1])), rel=1e-15)


def test_frequency_response_is_low_pass():
    model = TubeModel(TubeConfig(), 256.0)
    gains = {}
    for f in (0.02, 8.0):
        periods = 3
        t = np.arange(int((periods / f + (20.0 if f > 1 else 0.0)) * 256.0)) / 256.0
        _, z = _run(model, _offset_sine(f, t))
        last = t >= t[-1] - 1.0 / f
        gains[f] = np.ptp(z[last])
    assert gains[8.0] < 0.4 * gains[0.02]


def _fit_error(coef: np.ndarray, cap: np.ndarray, z: np.ndarray) -> float:
    """RMS error of z = f(C), % of the displacement range."""
    err = np.polynomial.polynomial.polyval(cap, coef) - z
    return 100.0 * math.sqrt(float(np.mean(err * err))) / float(np.ptp(z))


def test_cubic_sensing_model_is_rate_dependent():
    fs = 256.0
    model = TubeModel(TubeConfig(), fs)
    runs = {}
    for f in (0.02, 0.05, 0.1):
        t = np.arange(int(4.0 / f * fs)) / fs
        cap, z = _run(model, _offset_sine(f, t))
        keep = t >= 1.0 / f  # drop the first period (start-up creep)
        runs[f] = (cap[keep], z[keep])
    coef = np.polynomial.polynomial.polyfit(*runs[0.05], 3)
    err = {f: _fit_error(coef, *runs[f]) for f in runs}
    # Table II: best at the calibration frequency, worse at 0.02 Hz and at 0.1 Hz.
    assert err[0.05] < 2.0
    assert err[0.02] > 1.5 * err[0.05]
    assert err[0.1] > 1.2 * err[0.05]


def test_probe_current_amplitude():
    cfg = TubeConfig()
    model = TubeModel(cfg, FS)
    port = TubePort(cfg)
    c = model.rest_capacitance
    theta = 2.0 * math.pi * 32.0 * np.arange(64) / FS
    n = theta.shape[0]
    i = port.current(np.zeros(n), np.zeros(n), 100.0 * np.sin(theta), 100.0 * np.cos(theta),
                     32.0, np.full(n, c), np.zeros(n))
    amplitude = 2.0 / n * abs(np.fft.rfft(i)[2])
    assert amplitude == pytest.approx(2.0 * math.pi * 32.0 * c * 100.0, rel=1e-3)
    assert amplitude == pytest.approx(12.4e-6, rel=0.01)


def test_dc_divider_eq1():
    cfg = TubeConfig(electrode_resistance=1e6, leakage_resistance=1e8)
    port = TubePort(cfg)
    v = np.full(4, 1000.0)
    zeros = np.zeros(4)
    i = port.current(v, zeros, zeros, zeros, 32.0, np.full(4, 6e-10), zeros)
    np.testing.assert_allclose(port.capacitor_voltage(v, i), 1000.0 * 1e8 / (2e6 + 1e8))


@pytest.mark.parametrize(('field', 'value'), [
    ('thickness', -1.0), ('relative_permittivity', 0.0), ('load_mass', math.nan),
    ('creep_time', math.inf),
])
def test_bad_config_is_rejected(field, value):
    with pytest.raises(BenchModelError, match=f'TubeConfig.{field} must be finite and > 0'):
        TubeConfig(**{field: value})


def test_thickness_above_radius_is_rejected():
    with pytest.raises(BenchModelError, match='thickness must be < mean_radius'):
        TubeConfig(thickness=8e-3)


def test_slack_tube_is_rejected():
    model = TubeModel(TubeConfig(), FS)
    with pytest.raises(BenchModelError, match='slack'):
        model.advance(np.zeros(4), -1.0)
