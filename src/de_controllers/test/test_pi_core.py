"""Tests of the PI controller on a first-order actuator plant."""

import math

import numpy as np
import pytest

from de_controllers.pi import PiConfig
from de_controllers.pi import PiConfigError
from de_controllers.pi import PiController
from de_controllers.pi import PiInputError

# Plant: y' = (G u - y) / TAU, 0.6 mm at 2 kV, 0.5 s; updates at the estimator's 32 Hz.
G, TAU, DT = 0.3e-6, 0.5, 1.0 / 32.0


def simulate(controller, setpoint, seconds=30.0):
    """Run the loop with the exact zero-order-hold plant; return y and u per step."""
    decay = math.exp(-DT / TAU)
    y, ys, us = 0.0, [], []
    for k in range(int(seconds / DT)):
        u = controller.update(setpoint(k * DT), y, DT)
        y = decay * y + (1.0 - decay) * G * u
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


def test_step_has_zero_steady_state_error():
    ys, us = simulate(PiController(), lambda t: 0.4e-3)
    assert ys[-1] == pytest.approx(0.4e-3, rel=1e-6)
    assert us[-1] == pytest.approx(0.4e-3 / G, rel=1e-6)


def test_output_limits_hold_on_an_unreachable_setpoint():
    ys, us = simulate(PiController(), lambda t: 1.0e-3, seconds=10.0)
    assert us.max() == 2000.0 and us.min() >= 0.0
    assert ys[-1] == pytest.approx(G * 2000.0, rel=1e-3)
    _, us = simulate(PiController(), lambda t: -1.0e-3, seconds=2.0)
    assert np.all(us == 0.0)


def test_rate_limit():
    pi = PiController(PiConfig(rate_limit=500.0))
    _, us = simulate(pi, lambda t: 0.5e-3, seconds=10.0)
    steps = np.abs(np.diff(np.concatenate([[0.0], us])))
    assert steps.max() <= 500.0 * DT + 1e-9
    assert steps.max() == pytest.approx(500.0 * DT)


@pytest.mark.parametrize('mode', ['back_calculation', 'clamping'])
def test_anti_windup_reduces_overshoot_after_saturation(mode):
    # Aggressive gains saturate the 2 kV output on a 0.55 mm step.
    def overshoot(anti_windup):
        cfg = PiConfig(kp=2.0e6, ki=2.0e7, anti_windup=anti_windup)
        ys, us = simulate(PiController(cfg), lambda t: 0.55e-3)
        assert us.max() == 2000.0
        assert ys[-1] == pytest.approx(0.55e-3, rel=1e-6)
        return ys.max() / 0.55e-3 - 1.0

    plain, guarded = overshoot('none'), overshoot(mode)
    assert plain > 0.08  # measured 9.1 %
    assert guarded < 0.5 * plain  # measured 3.2 % (back-calculation), 2.9 % (clamping)


def test_setpoint_weight_zero_is_bumpless():
    for weight, expected_jump in ((1.0, 1.0e6 * 0.1e-3), (0.0, 0.0)):
        pi = PiController(PiConfig(kp=1.0e6, setpoint_weight=weight))
        pi.reset(output=1000.0, setpoint=0.3e-3, measurement=0.3e-3)
        assert pi.update(0.3e-3, 0.3e-3, DT) == pytest.approx(1000.0)
        # The integrator's own step ki e dt comes one update later.
        jump = pi.update(0.4e-3, 0.3e-3, DT) - 1000.0
        assert jump == pytest.approx(expected_jump, abs=1e-9)


def test_feed_forward_alone_inverts_the_static_plant():
    pi = PiController(PiConfig(kp=0.0, ki=0.0), feed_forward=lambda r: r / G)
    ys, _ = simulate(pi, lambda t: 0.3e-3, seconds=10.0)
    assert ys[-1] == pytest.approx(0.3e-3, rel=1e-6)


def test_open_loop_slews_to_the_clipped_command_and_the_pi_continues_from_it():
    pi = PiController(PiConfig(kp=1.0e6, output_max=2000.0, rate_limit=1000.0))
    # 2.5 kV asked, 2 kV allowed, reached at 1000 V/s: 31.25 V per 1/32 s step
    volts = [pi.open_loop(2500.0, DT) for _ in range(70)]
    np.testing.assert_allclose(volts[:3], [31.25, 62.5, 93.75], rtol=1e-12)
    assert volts[63] == 2000.0 and volts[-1] == 2000.0 and max(volts) == 2000.0
    assert pi.open_loop(-100.0, 1.0) == 1000.0  # down at the same slew, 1 s
    assert pi.open_loop(-100.0, 2.0) == 0.0  # and held at output_min
    # closing the loop: no bump, only kp e acts on top of the last open-loop voltage
    pi.open_loop(500.0, 1.0)
    assert pi.update(0.3e-3, 0.3e-3, DT) == pytest.approx(500.0, abs=1e-9)
    assert pi.update(0.31e-3, 0.3e-3, DT) == pytest.approx(500.0 + 1.0e6 * 0.01e-3)


@pytest.mark.parametrize(('args', 'match'), [
    ((math.nan, DT), 'command must be finite'),
    ((100.0, 0.0), 'dt must be > 0'),
])
def test_open_loop_rejects_bad_inputs(args, match):
    pi = PiController()
    with pytest.raises(PiInputError, match=match):
        pi.open_loop(*args)
    assert pi.output == 0.0


def test_reset_clears_state():
    pi = PiController()
    simulate(pi, lambda t: 0.4e-3, seconds=2.0)
    assert pi.integral != 0.0
    pi.reset()
    assert pi.integral == 0.0 and pi.output == 0.0


@pytest.mark.parametrize(('args', 'match'), [
    ((math.nan, 0.0, DT), 'setpoint must be finite'),
    ((0.0, math.nan, DT), 'measurement must be finite'),
    ((0.0, 0.0, 0.0), 'dt must be > 0'),
    ((0.0, math.inf, DT), 'measurement must be finite'),
    ((0.0, 0.0, math.nan), 'dt must be finite'),
    ((0.0, 0.0, math.inf), 'dt must be finite'),
    ((0.0, 0.0, -DT), 'dt must be > 0'),
])
def test_rejects_bad_inputs(args, match):
    pi = PiController()
    with pytest.raises(PiInputError, match=match):
        pi.update(*args)
    assert pi.integral == 0.0  # a rejected call changes nothing


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'kp': -1.0}, 'kp must be finite and >= 0'),
    ({'output_min': 10.0, 'output_max': 5.0}, 'output_min must be < output_max'),
    ({'rate_limit': 0.0}, 'rate_limit must be > 0'),
    ({'anti_windup': 'reset'}, 'anti_windup must be'),
    ({'setpoint_weight': 1.5}, 'setpoint_weight must be in'),
    ({'initial_output': 3000.0}, 'initial_output must be within'),
])
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(PiConfigError, match=match):
        PiConfig(**kwargs)
