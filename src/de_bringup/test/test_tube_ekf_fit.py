"""The stack EKF's model fitted to the tube: recovery of known parameters from synthetic data."""

import dataclasses
import math

import numpy as np
import pytest

from de_bringup.analysis import tube_ekf_fit as tf
from de_models import stack as mat
from de_models.stack import StackParameters

FS = 256.0  # Hz: a coarser grid than the bench's 1024 Hz keeps the least squares fast


def known_params():
    base = StackParameters(youngs_modulus=4.4e5, eta_e=5.6e4, e1=3.7e4, eta1=4.1e5,
                           volume=tf.TUBE_VOLUME, z0=tf.TUBE_LENGTH, c_p0=0.617e-9,
                           kappa=6.3, tau_p=620.0, r_s=tf.TUBE_SERIES_RESISTANCE, n_layers=1)
    return dataclasses.replace(base, mass=tf.inertial_mass(base, FS))


def sine_voltage(duration=60.0, frequency=0.05):
    t = np.arange(int(duration * FS)) / FS
    return 1000.0 * (1.0 - np.cos(2.0 * math.pi * frequency * t))


def test_capacitance_law_is_recovered():
    prm = known_params()
    z = np.linspace(0.0, 0.7e-3, 50)
    c = mat.capacitance(z / tf.TUBE_LENGTH, prm)
    c_p0, kappa, res = tf.fit_capacitance_law(z, c)
    assert c_p0 == pytest.approx(prm.c_p0, rel=1e-9)
    assert kappa == pytest.approx(prm.kappa, rel=1e-9)
    assert res < 1e-12


def test_capacitance_law_needs_spread():
    with pytest.raises(tf.TubeFitError):
        tf.fit_capacitance_law(np.zeros(10), np.full(10, 6e-10))


def test_mechanics_are_recovered_from_a_simulated_run():
    prm = known_params()
    v = sine_voltage()
    eps = tf.simulate_strain(v, FS, prm)
    assert np.all(np.isfinite(eps)) and 5e-3 < eps.max() < 8e-3  # ~0.7 mm at 2 kV
    z = eps * prm.z0 + 1.0e-6 * np.random.default_rng(0).standard_normal(eps.size)
    z[np.arange(z.size) % 8 != 7] = math.nan  # the laser once per block
    base = dataclasses.replace(prm, youngs_modulus=1.0e6, eta_e=1.0e3, e1=1.0e3, eta1=1.0e3)
    fitted, err = tf.fit_mechanics(v, z, FS, base, skip=20.0)
    assert err < 0.5  # % of the range: the laser noise (1 um of 0.7 mm is 0.15 %)
    for name in ('youngs_modulus', 'eta_e'):
        assert getattr(fitted, name) == pytest.approx(getattr(prm, name), rel=0.05), name
    # the slow Maxwell branch is seen through its effect; its time constant is identified
    assert fitted.eta1 / fitted.e1 == pytest.approx(prm.eta1 / prm.e1, rel=0.2)
    assert fitted.mass == pytest.approx(tf.inertial_mass(fitted, FS), rel=1e-12)


def test_leakage_is_recovered():
    rng = np.random.default_rng(1)
    v = sine_voltage(30.0)
    c_rate = 1e-12 * np.sin(np.arange(v.size) / FS)
    i = v / 1.0e12 + v * c_rate + 5e-9 * rng.standard_normal(v.size) / 100.0
    assert tf.fit_leakage(v, i, c_rate) == pytest.approx(1.0e-12, rel=0.01)


def test_whole_fit_and_parameter_file(tmp_path):
    prm = known_params()
    v_p = sine_voltage()
    eps = tf.simulate_strain(v_p, FS, prm)
    c = np.asarray(mat.capacitance(eps, prm))
    c_rate = np.gradient(c) * FS
    i = v_p / (prm.tau_p / prm.c_p0) + v_p * c_rate  # leakage and charge modulation
    v = v_p + prm.r_s * i
    fit = tf.fit_tube_ekf(v, i, eps * prm.z0, c, FS, skip=20.0, decimate=8)
    assert fit.params.c_p0 == pytest.approx(prm.c_p0, rel=1e-6)
    assert fit.params.kappa == pytest.approx(prm.kappa, rel=1e-4)
    assert fit.params.tau_p == pytest.approx(prm.tau_p, rel=0.01)
    assert fit.params.youngs_modulus == pytest.approx(prm.youngs_modulus, rel=0.02)
    assert fit.model_error_percent < 0.2
    path = tf.write_parameter_file(fit, tmp_path / 'cal.yaml', source='test')
    from de_bringup.graph.parameters import load_params_file
    loaded = load_params_file(path, 'ekf_estimator')
    assert StackParameters(**loaded) == fit.params
