"""Tests of the stack material law (de_models.stack)."""

import math

import numpy as np
import pytest

from de_models import stack as mat
from de_models.stack import MaterialError
from de_models.stack import StackParameters

PRM = StackParameters()


def energy_at(voltage: float) -> float:
    return 0.5 * PRM.c_p0 * voltage * voltage


def test_derived_parameters_match_the_model_notes():
    assert PRM.gamma1 == pytest.approx(30.38, rel=1e-3)
    assert PRM.area0 == pytest.approx(1.458e-4, rel=1e-3)
    assert PRM.r_p0 == pytest.approx(4.0e9, rel=1e-12)
    assert PRM.layer_thickness == pytest.approx(50e-6, rel=1e-12)


def test_elastic_tension_is_neo_hookean_with_modulus_y():
    eps = np.linspace(-0.05, 0.1, 7)
    s = 1.0 - eps
    np.testing.assert_allclose(mat.elastic_tension(eps, PRM),
                               PRM.youngs_modulus / 3 * (1 / s - s ** 2), rtol=1e-14)
    assert float(mat.elastic_tension_slope(0.0, PRM)) == pytest.approx(PRM.youngs_modulus)
    h = 1e-6
    fd = (mat.elastic_tension(eps + h, PRM) - mat.elastic_tension(eps - h, PRM)) / (2 * h)
    np.testing.assert_allclose(mat.elastic_tension_slope(eps, PRM), fd, rtol=1e-7)


def test_capacitance_and_leakage_keep_tau_p_constant():
    eps = np.array([0.0, 0.01, 0.05])
    c = mat.capacitance(eps, PRM)
    assert c[0] == pytest.approx(6e-9)
    assert c[1] == pytest.approx(6e-9 / 0.99 ** 1.85, rel=1e-14)
    np.testing.assert_allclose(c * mat.parallel_resistance(eps, PRM), PRM.tau_p, rtol=1e-14)
    np.testing.assert_allclose(mat.area(eps, PRM), PRM.area0 / (1 - eps), rtol=1e-14)


def test_electrostatic_tension_from_charge_equals_the_energy_form():
    q, eps = 13e-6, 0.02
    u = mat.energy_from_charge(q, eps, PRM)
    assert float(u) == pytest.approx(0.5 * q * float(mat.voltage_from_charge(q, eps, PRM)))
    assert float(mat.electrostatic_tension_from_charge(q, eps, PRM)) == pytest.approx(
        float(mat.electrostatic_tension_from_energy(u, PRM)), rel=1e-13)


@pytest.mark.parametrize(('voltage', 'strain'), [(1.5e3, 0.0089), (2.0e3, 0.0159),
                                                 (2.5e3, 0.0248)])
def test_static_strain_matches_the_model_notes(voltage, strain):
    assert mat.static_strain(energy_at(voltage), PRM) == pytest.approx(strain, abs=0.00006)


def test_static_strain_under_a_tensile_load():
    # 2 N at 2.5 kV: about 1.23 % (MODEL_NOTES.md); sigma = F / A(eps), solved jointly.
    eps = 0.02
    for _ in range(50):
        eps = mat.static_strain(energy_at(2.5e3), PRM,
                                float(mat.load_tension_from_force(2.0, eps, PRM)))
    assert eps == pytest.approx(0.0123, abs=0.0002)
    sigma = float(mat.static_load_tension(energy_at(2.5e3), eps, PRM))
    assert sigma * float(mat.area(eps, PRM)) == pytest.approx(2.0, rel=1e-9)


def test_a_tension_no_strain_below_1_holds_is_refused_by_name():
    # a field energy whose Maxwell pressure exceeds what any float strain < 1 holds
    # (the bracket reached eps = 1.0 and divided by zero)
    with pytest.raises(MaterialError, match='no strain below 1 holds'):
        mat.static_strain(1.0e16, PRM)  # 1.4e22 Pa, beyond the ~3.2e21 of eps = 1 - 2^-53
    with pytest.raises(MaterialError, match='no strain below 1 holds'):
        mat.static_strain(0.0, PRM, sigma_load=-1.0e30)


def test_static_strain_rejects_negative_energy():
    with pytest.raises(MaterialError, match='energy must be finite and >= 0'):
        mat.static_strain(-1.0, PRM)


@pytest.mark.parametrize(('field', 'value'), [('youngs_modulus', 0.0), ('kappa', -1.0),
                                              ('tau_p', math.inf), ('r_s', -1.0),
                                              ('n_layers', 0), ('volume', math.nan)])
def test_bad_parameters_raise_naming_the_field(field, value):
    with pytest.raises(MaterialError, match=f'StackParameters.{field} must be'):
        StackParameters(**{field: value})


@pytest.mark.parametrize('voltage', [500.0, 1.5e3, 2.0e3, 2.5e3])
def test_rest_state_at_a_voltage_solves_eq19_with_eq22(voltage):
    # Table 1 in numbers: the unloaded stack at rest balances the neo-Hookean tension (stack Eq. 3)
    # against 2 U / V with U = C_p(eps) v^2 / 2 (stack Eq. 7, 19, 22); solved here by bisection
    from scipy.optimize import brentq

    def balance(e):
        elastic = 1.08e6 / 3.0 * (1.0 / (1.0 - e) - (1.0 - e) ** 2)
        return elastic - 6e-9 / (1.0 - e) ** 1.85 * voltage ** 2 / 1.4e-6

    eps_ref = brentq(balance, 0.0, 0.5, xtol=1e-15)
    eps, q = mat.rest_state(voltage, PRM)
    assert eps == pytest.approx(eps_ref, rel=1e-9)
    assert q == pytest.approx(6e-9 / (1.0 - eps_ref) ** 1.85 * voltage, rel=1e-9)


def test_rest_state_at_2_kv_is_about_1_6_percent_and_0_at_0_v():
    # small-strain estimate C_p0 v^2 / (V Y) = 1.59 %, raised a little by C_p(eps) growing
    eps, q = mat.rest_state(2.0e3, PRM)
    assert 0.0159 < eps < 0.0170 and q == pytest.approx(12.37e-6, rel=0.001)
    eps0, q0 = mat.rest_state(0.0, PRM)
    assert eps0 == pytest.approx(0.0, abs=1e-15) and q0 == 0.0


@pytest.fixture
def solves(monkeypatch, tmp_path):
    """The rest-state memo in a fresh directory; returns the list of strains solved so far."""
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'cache'))
    solved = []
    solve = mat.rest_strain

    def counted(*args, **kwargs):
        solved.append(solve(*args, **kwargs))
        return solved[-1]

    monkeypatch.setattr(mat, 'rest_strain', counted)
    return solved


@pytest.mark.parametrize('voltage, params', [
    (0.0, PRM), (500.0, PRM), (2.0e3, PRM),
    (1.2e3, StackParameters(youngs_modulus=0.9e6, kappa=2.0, c_p0=5.5e-9))])
def test_rest_state_is_solved_once_and_read_back_bit_for_bit(solves, voltage, params):
    first = mat.rest_state(voltage, params)
    again = mat.rest_state(voltage, params)
    assert len(solves) == 1  # the second came from the memo
    assert [x.hex() for x in again] == [x.hex() for x in first]  # -0.0 and 0.0 differ too
    assert first[0] == solves[0]


def test_another_voltage_or_material_is_solved_again(solves):
    mat.rest_state(1.0e3, PRM)
    mat.rest_state(math.nextafter(1.0e3, 2.0e3), PRM)  # one ulp more
    mat.rest_state(1.0e3, StackParameters(tau_p=25.0))
    assert len(solves) == 3
    assert mat.rest_state(1.0e3, PRM) == mat.rest_state(1.0e3, PRM) and len(solves) == 3


def test_a_damaged_memo_is_solved_again_and_rewritten(solves):
    solved = mat.rest_state(2.0e3, PRM)
    memo = mat.rest_state_memo(2.0e3, PRM)
    memo.write_text('0x1.8p-7')  # one value of two
    assert mat.rest_state(2.0e3, PRM) == solved and len(solves) == 2
    assert memo.read_text().split() == [x.hex() for x in solved]


def test_an_unwritable_memo_directory_still_gives_the_rest_state(monkeypatch, tmp_path):
    blocker = tmp_path / 'a_file'
    blocker.write_text('')
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(blocker / 'cache'))  # cannot be made
    eps, q = mat.rest_state(2.0e3, PRM)
    assert 0.0159 < eps < 0.0170 and q == pytest.approx(12.37e-6, rel=0.001)
