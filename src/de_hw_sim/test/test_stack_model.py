"""Tests of the DE stack transducer truth model (Hoffstadt & Maas 2019, stack Eq. 2-12)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack import HeldStackIntegrator
from de_hw_sim.stack import StackIntegrator
from de_hw_sim.stack import StackModelError
from de_models import stack_sample
from de_models.stack import elastic_tension
from de_models.stack import energy_from_charge
from de_models.stack import load_tension_from_force
from de_models.stack import MaterialError
from de_models.stack import neo_hookean_tension
from de_models.stack import StackParameters
from de_models.stack import static_strain_at_voltage
from de_models.stack_sample import actuation_tension
from de_models.stack_sample import coefficients

FS = 20000.0
DT = 1.0 / FS


def derivatives(t, x, u, config):
    """The free stack's state derivative (stack Eq. 6, 10) as solve_ivp takes it."""
    del t
    return np.array(stack_sample.free_rates(*(float(v) for v in x), float(u[0]), float(u[1]),
                                            stack_sample.coefficients(config)))

def _reference(config, currents, forces):
    """solve_ivp (DOP853, rtol 1e-11) over the same zero-order-held inputs, sample by sample."""
    x = np.zeros(4)
    out = np.empty((currents.size, 4))
    for k in range(currents.size):
        u = np.array([currents[k], forces[k]])
        sol = solve_ivp(lambda t, y: derivatives(t, y, u, config), (0.0, DT), x,
                        method='DOP853', rtol=1e-11, atol=[1e-14, 1e-10, 1e-14, 1e-18])
        x = sol.y[:, -1]
        out[k] = x
    return out


def _inputs(n, rng):
    """Charge injection for 4 ms with a ripple, then an idle converter, and a 2 N load step."""
    t = np.arange(n) * DT
    current = np.where(t < 4e-3, 3e-3 * (1.0 + 0.3 * rng.standard_normal(n)), 0.0)
    force = np.where(t >= n * DT / 2, 2.0, 0.0)
    return current, force


@pytest.mark.parametrize(('substeps', 'tolerance'), [(1, 1e-3), (2, 1e-4)])
def test_rk4_matches_solve_ivp_over_a_few_ms(substeps, tolerance):
    config = StackParameters()
    rng = np.random.default_rng(1)
    current, force = _inputs(100, rng)  # 5 ms, load step at 2.5 ms
    ref = _reference(config, current, force)
    ours = StackIntegrator(config, DT, substeps=substeps).run(current, force)
    # strain to a fraction of its peak (measured: 6e-4 with 1 step, 3e-5 with 2 steps per
    # sample), charge to 1e-12 relative (the charge row is linear)
    peak = np.max(ref[:, 0])
    np.testing.assert_allclose(ours[:, 0], ref[:, 0], rtol=0, atol=tolerance * peak)
    np.testing.assert_allclose(ours[:, 3], ref[:, 3], rtol=1e-12, atol=1e-20)
    assert ref[-1, 3] == pytest.approx(np.sum(current) * DT, rel=1e-3)


def test_rk4_matches_solve_ivp_over_100_ms_with_two_substeps():
    config = StackParameters()
    n = 2000
    rng = np.random.default_rng(2)
    current, force = _inputs(n, rng)  # 12 uC injected, 2 N load from 50 ms
    t = np.arange(n) * DT
    u_of_t = np.stack([current, force])

    def rhs(tt, y):
        k = min(int(tt * FS), n - 1)
        return derivatives(tt, y, u_of_t[:, k], config)

    sol = solve_ivp(rhs, (0.0, n * DT), np.zeros(4), method='DOP853', rtol=1e-10,
                    atol=[1e-14, 1e-10, 1e-14, 1e-18], t_eval=t + DT, max_step=DT / 2)
    ours = StackIntegrator(config, DT, substeps=2).run(current, force)
    peak = np.max(sol.y[0])
    assert np.max(np.abs(ours[:, 0] - sol.y[0])) < 2e-4 * peak
    np.testing.assert_allclose(ours[:, 3], sol.y[3], rtol=1e-7, atol=1e-16)
    assert peak > 0.005  # the run did move the stack


@pytest.mark.parametrize(('voltage', 'notes'), [(1500.0, 0.0089), (2000.0, 0.0159),
                                                (2500.0, 0.0248)])
def test_static_strain_matches_model_notes(voltage, notes):
    # The notes neglect C_p(eps): that reading agrees to 1 %; the full model holds the voltage
    # on a capacitance that grows with the strain, which raises the strain by 1-6 %.
    assert static_strain_at_voltage(voltage, constant_capacitance=True) == pytest.approx(
        notes, rel=0.01)
    full = static_strain_at_voltage(voltage)
    assert notes * 1.01 < full < notes * 1.06


def test_tensile_load_reduces_static_strain():
    free = static_strain_at_voltage(2500.0, 0.0)
    loaded = static_strain_at_voltage(2500.0, 2.0)
    assert static_strain_at_voltage(2500.0, 2.0, constant_capacitance=True) == pytest.approx(
        0.0123, rel=0.01)
    assert loaded == pytest.approx(0.0129, rel=0.02)
    assert loaded < 0.55 * free


def test_integrator_settles_at_the_constant_charge_equilibrium_under_load():
    config = StackParameters()
    q = 14e-6  # C, about 2.2 kV
    stack = StackIntegrator(config, DT, state=np.array([0.0, 0.0, 0.0, q]))
    for _ in range(4000):  # 200 ms, holding q against the leakage (stack Eq. 10)
        stack.step(stack.q / config.tau_p, 1.0)

    def residual(eps):
        return (2.0 * float(energy_from_charge(q, eps, config)) / config.volume
                - float(elastic_tension(eps, config))
                - float(load_tension_from_force(1.0, eps, config)))

    expected = brentq(residual, 0.0, 0.2)
    assert stack.eps == pytest.approx(expected, rel=1e-4)
    assert abs(stack.eps_dot) < 1e-6


def test_energy_row_follows_from_charge_state():
    # dU/dt = v_p i - 2 U / tau_p - kappa U eps_dot / (1 - eps): stack Eq. (6)'s row with kappa
    # for 2
    config = StackParameters()
    x = np.array([0.02, 0.5, 0.001, 12e-6])
    u = np.array([2e-3, 0.3])
    xd = derivatives(0.0, x, u, config)
    h = 1e-9
    u_now = float(energy_from_charge(x[3], x[0], config))
    u_next = float(energy_from_charge(x[3] + h * xd[3], x[0] + h * xd[0], config))
    v_p = x[3] / (config.c_p0 / (1 - x[0]) ** config.kappa)
    expected = (v_p * u[0] - 2 * u_now / config.tau_p
                - config.kappa * u_now * x[1] / (1 - x[0]))
    assert (u_next - u_now) / h == pytest.approx(expected, rel=1e-5)


def test_the_neo_hookean_law_has_youngs_modulus_as_its_small_strain_slope():
    config = StackParameters()
    y3 = config.youngs_modulus / 3.0
    assert neo_hookean_tension(1.0, y3) == 0.0  # at rest, stack Eq. (3)
    strain = 1e-6
    assert neo_hookean_tension(1.0 - strain, y3) == pytest.approx(
        config.youngs_modulus * strain, rel=1e-5)
    # 20 % compression: 1.017 x the linear law's tension (the neo-Hookean curve of stack Eq. 3)
    assert neo_hookean_tension(0.8, y3) == pytest.approx(
        config.youngs_modulus * 0.2 * 1.0167, rel=1e-4)


def test_actuation_tension_at_rest_is_the_electrostatic_tension_2_u_over_v():
    config = StackParameters()
    k = coefficients(config)
    q = 12e-6  # C
    energy = q * q / (2.0 * config.c_p0)  # stack Eq. (11) at eps = 0, J
    assert actuation_tension(1.0, 0.0, 0.0, q, k) == pytest.approx(
        2.0 * energy / config.volume, rel=1e-12)  # stack Eq. (4)
    # the damper and the Maxwell spring pull against it (stack Eq. 2)
    assert actuation_tension(1.0, 0.1, 0.0, 0.0, k) == pytest.approx(-config.eta_e * 0.1)
    assert actuation_tension(1.0, 0.0, 0.01, 0.0, k) == pytest.approx(-config.e1 * 0.01)


def test_paper_derived_constants():
    config = StackParameters()
    assert config.gamma1 == pytest.approx(30.4, rel=1e-3)
    assert config.area0 == pytest.approx(1.458e-4, rel=1e-3)
    assert config.r_p0 == pytest.approx(4e9)


@pytest.mark.parametrize(('field', 'value'), [('youngs_modulus', -1.0), ('kappa', 0.0),
                                              ('volume', math.nan), ('z0', math.inf)])
def test_bad_stack_config_raises_naming_the_field(field, value):
    with pytest.raises(MaterialError, match=f'StackParameters.{field} must be finite and > 0'):
        StackParameters(**{field: value})


def test_bad_integrator_arguments_raise():
    with pytest.raises(StackModelError, match='substeps must be an integer >= 1, got 0'):
        StackIntegrator(StackParameters(), DT, substeps=0)
    with pytest.raises(StackModelError, match='sample_time must be finite and > 0'):
        StackIntegrator(StackParameters(), 0.0)
    with pytest.raises(StackModelError, match='state must be 4 finite values'):
        StackIntegrator(StackParameters(), DT, state=np.zeros(3))


def test_leaving_the_model_range_raises():
    stack = StackIntegrator(StackParameters(), DT, state=np.array([0.0, 0.0, 0.0, 1e-3]))
    with pytest.raises(StackModelError, match='strain left the model range'):
        for _ in range(200):
            stack.step(0.0, 0.0)


# -- held strain: the position-controlled drive (blocked, Fig. 8 / 13; stepped, Fig. 14) -----

def _held_reference(config, drive, currents):
    """solve_ivp of the held system [eps, eps_dot, eps_1, q] with the drive's ODE."""
    w = 1.0 / drive.time_constant
    a = config.e1 / config.eta1
    x = np.array([drive.step_strains[0], 0.0, 0.0, 0.0])
    out = np.empty((currents.size, 4))
    for k in range(currents.size):
        r = drive.reference(k * DT)
        i = currents[k]

        def rhs(t, y):
            return [y[1], w * w * (r - y[0]) - 2.0 * w * y[1], y[1] - a * y[2],
                    i - y[3] / config.tau_p]

        sol = solve_ivp(rhs, (0.0, DT), x, method='DOP853', rtol=1e-12,
                        atol=[1e-15, 1e-12, 1e-15, 1e-18])
        x = sol.y[:, -1]
        out[k] = x
    return out


def test_held_integrator_matches_solve_ivp_through_a_strain_step():
    config = StackParameters()
    drive = DriveConfig(step_times=(0.0, 2.0e-3), step_strains=(0.0, 0.01),
                        time_constant=0.5e-3)
    current = np.where(np.arange(200) < 80, 2e-3, 0.0)  # 8 uC in 4 ms, then idle
    ref = _held_reference(config, drive, current)
    held = HeldStackIntegrator(config, drive, DT)
    ours = []
    for i in current:
        held.step(float(i), 5.0)  # the load input must have no effect
        ours.append(held.state)
    ours = np.array(ours)
    np.testing.assert_allclose(ours[:, 0], ref[:, 0], rtol=0, atol=1e-12)  # closed form
    np.testing.assert_allclose(ours[:, 2], ref[:, 2], rtol=0, atol=1e-3 * np.max(ref[:, 2]))
    np.testing.assert_allclose(ours[:, 3], ref[:, 3], rtol=1e-10, atol=1e-20)
    assert ours[-1, 0] == pytest.approx(0.01, abs=1e-7)  # the drive arrived
    assert np.max(ref[:, 2]) > 1e-3  # the Maxwell spring took part of the step


def test_blocked_stack_reads_the_blocking_force_of_eq_21():
    config = StackParameters()
    q = 12e-6  # C: 2 kV on 6 nF, U = 12 mJ
    held = HeldStackIntegrator(config, DriveConfig(), DT, charge=q)
    for _ in range(2000):  # 100 ms holding the charge against the leakage
        held.step(held.q / config.tau_p, 0.0)
    energy = float(energy_from_charge(q, 0.0, config))
    assert held.eps == 0.0 and held.eps_dot == 0.0
    # F_act = A_0 sigma_act = A_0 2 U / V = 2 U / z_0 at eps = 0 (stack Eq. 4, 21): 2.5 N
    assert held.load_force() == pytest.approx(2.0 * energy / config.z0, rel=1e-9)
    assert held.load_force() == pytest.approx(2.5, rel=1e-3)


def test_held_reaction_equals_the_load_that_holds_a_free_stack_there():
    # A free stack under 1 N at a held charge settles at eps_F; clamped at eps_F with the
    # same charge, the load cell must read the same 1 N.
    config = StackParameters()
    q = 14e-6
    free = StackIntegrator(config, DT, state=np.array([0.0, 0.0, 0.0, q]))
    for _ in range(6000):
        free.step(free.q / config.tau_p, 1.0)
    drive = DriveConfig(step_strains=(free.eps,))
    held = HeldStackIntegrator(config, drive, DT, charge=q)
    for _ in range(6000):  # 300 ms: the Maxwell spring (eta_1 / E_1 = 11 ms) relaxed
        held.step(held.q / config.tau_p, 0.0)
    assert held.load_force() == pytest.approx(1.0, abs=1e-5)


def test_drive_step_rises_as_a_critically_damped_servo_and_relaxes_the_force():
    config = StackParameters()
    tau = 1.0e-3
    drive = DriveConfig(step_times=(0.0, 10.0e-3), step_strains=(0.0, 0.01),
                        time_constant=tau)
    held = HeldStackIntegrator(config, drive, DT, charge=12e-6)
    strain, force = [], []
    for _ in range(1200):  # 60 ms
        strain.append(held.eps)
        force.append(held.load_force())
        held.step(held.q / config.tau_p)
    strain, force = np.array(strain), np.array(force)
    t = np.arange(strain.size) * DT
    assert np.all(strain[t < 10.0e-3] == 0.0)  # held until the step's sample
    rise = t[np.argmax(strain >= 0.009)] - t[np.argmax(strain >= 0.001)]
    assert rise == pytest.approx(3.357 * tau, abs=DT)  # 10-90 % of (1 + t/tau) e^(-t/tau)
    # compressing the stack 1 % costs the elastic tension sigma_elast(1 %) A(1 %) = 1.59 N
    # (stack Eq. 3, 21) and, while it moves, viscosity and the Maxwell spring
    expected = (2.0 * float(energy_from_charge(12e-6, 0.01, config)) / config.volume
                - float(elastic_tension(0.01, config))) * config.area0 / 0.99
    assert force[-1] == pytest.approx(expected, abs=0.01)
    # the Maxwell spring (E_1 1 % A = 0.23 N if fully stretched) dips it below the relaxed
    # force while the stack moves
    assert np.min(force) < force[-1] - 0.1


@pytest.mark.parametrize(('kwargs', 'match'), [
    (dict(step_times=(0.0, 1.0), step_strains=(0.0,)), 'as long as each other'),
    (dict(step_times=(0.1,), step_strains=(0.0,)), 'must start at 0 s and increase'),
    (dict(step_times=(0.0, 0.2, 0.1), step_strains=(0.0, 0.01, 0.0)), 'start at 0 s and'),
    (dict(step_strains=(0.95,)), r'step_strains must lie in \(-0.5, 0.9\)'),
    (dict(step_strains=(math.nan,)), 'steps must be finite'),
    (dict(time_constant=0.0), 'time_constant must be finite and > 0'),
])
def test_bad_drive_config_raises_with_a_clear_message(kwargs, match):
    with pytest.raises(StackModelError, match=match):
        DriveConfig(**kwargs)
