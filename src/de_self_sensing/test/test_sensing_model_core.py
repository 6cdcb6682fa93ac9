"""Tests of the cubic capacitance-to-displacement model (tube Eq. 10)."""

import numpy as np
import pytest

from de_self_sensing.sensing_model import CubicSensingModel
from de_self_sensing.sensing_model import SensingModelError

C_REF, C_SCALE = 0.615e-9, 0.015e-9
# A monotonic cubic in x = (C - C_ref) / C_scale: 0.2-0.6 mm over 0.60-0.63 nF.
TRUE = (0.4e-3, 0.18e-3, 0.01e-3, 0.01e-3)


def true_z(c):
    x = (c - C_REF) / C_SCALE
    return sum(a * x**k for k, a in enumerate(TRUE))


def test_fit_recovers_a_known_cubic():
    c = np.linspace(0.60e-9, 0.63e-9, 200)
    model = CubicSensingModel.fit(c, true_z(c))
    np.testing.assert_allclose(model.coefficients, TRUE, rtol=1e-9, atol=1e-15)
    assert model.capacitance_range == pytest.approx((0.60e-9, 0.63e-9), rel=1e-12)
    assert model.displacement(0.63e-9) == pytest.approx(0.6e-3, rel=1e-9)


def test_noisy_fit_is_accurate_to_the_noise():
    rng = np.random.default_rng(4)
    c = rng.uniform(0.60e-9, 0.63e-9, 2000)
    z = true_z(c) + 2e-6 * rng.standard_normal(c.size)  # 2 um laser noise
    model = CubicSensingModel.fit(c, z)
    grid = np.linspace(0.60e-9, 0.63e-9, 50)
    assert np.max(np.abs(model.displacement(grid) - true_z(grid))) < 0.5e-6


def test_one_capacitance_gives_the_bits_of_the_array_evaluation():
    # the node evaluates one estimate per block as a float; a bag analysis or a replay
    # evaluates arrays: both must give the same displacement to the last bit
    rng = np.random.default_rng(7)
    c = rng.uniform(0.55e-9, 0.68e-9, 5000)  # inside and outside the calibrated range
    for coefficients in (TRUE, tuple(rng.standard_normal(4) * 1e-3), (0.3e-3, -2e-4)):
        model = CubicSensingModel(coefficients, C_REF, C_SCALE)
        one_by_one = np.array([model.displacement(float(ck)) for ck in c])
        assert isinstance(model.displacement(float(c[0])), float)
        # exact: Horner's + and * in one order, IEEE-rounded alike by numpy's loops and floats
        np.testing.assert_array_equal(one_by_one, model.displacement(c))
    assert model.displacement(C_REF) == 0.3e-3


def test_strain_uses_the_110_mm_tube():
    model = CubicSensingModel(TRUE, C_REF, C_SCALE)
    assert model.strain(C_REF) == pytest.approx(0.4e-3 / 0.110)


def test_inverse_round_trips_and_guards_its_range():
    model = CubicSensingModel(TRUE, C_REF, C_SCALE)
    c = np.linspace(0.601e-9, 0.629e-9, 30)
    np.testing.assert_allclose(model.capacitance(model.displacement(c)), c, rtol=1e-12)
    assert model.capacitance(1.0e-3, clip=True) == pytest.approx(0.63e-9, rel=1e-12)
    with pytest.raises(SensingModelError, match='outside the calibrated range'):
        model.capacitance(1.0e-3)
    wavy = CubicSensingModel((0.0, 0.0, 1e-3), C_REF, C_SCALE)
    with pytest.raises(SensingModelError, match='not monotonic'):
        wavy.capacitance(0.5e-3)


def test_dict_round_trip_is_flat_and_exact():
    model = CubicSensingModel.fit(np.linspace(0.6e-9, 0.63e-9, 50),
                                  true_z(np.linspace(0.6e-9, 0.63e-9, 50)))
    data = model.to_dict()
    assert all(isinstance(x, float) for x in data['coefficients'])
    assert all(isinstance(data[k], float) for k in data if k != 'coefficients')
    assert CubicSensingModel.from_dict(data) == model
    with pytest.raises(SensingModelError, match=r"unknown \['gain'\]"):
        CubicSensingModel.from_dict({**data, 'gain': 1.0})


@pytest.mark.parametrize(('args', 'match'), [
    (((), C_REF, C_SCALE), 'coefficients must be non-empty'),
    ((TRUE, C_REF, 0.0), 'capacitance_scale must be finite and > 0'),
    ((TRUE, C_REF, C_SCALE, -1.0), 'length must be finite and > 0'),
])
def test_rejects_bad_parameters(args, match):
    with pytest.raises(SensingModelError, match=match):
        CubicSensingModel(*args)


def test_fit_rejects_bad_data():
    with pytest.raises(SensingModelError, match='needs more than 3 points'):
        CubicSensingModel.fit([1e-9, 2e-9], [0.0, 1e-3])
    with pytest.raises(SensingModelError, match='must vary'):
        CubicSensingModel.fit(np.full(10, 1e-9), np.arange(10.0))
