"""Tube analysis: the error measure, the calibration fit, de_calibrate's refusals."""

import math
from pathlib import Path

import numpy as np
import pytest

from de_bringup.analysis.calibration import write_parameter_file
from de_bringup.analysis.tube import error_percent
from de_bringup.analysis.tube import fit_calibration
from de_bringup.analysis.tube import TubeRun
from de_bringup.graph.parameters import load_params_file
from de_bringup.tools.de_calibrate import main as calibrate_main


def synthetic_run(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 32.0
    c = 627e-12 + 10e-12 * np.sin(2 * np.pi * 0.05 * t)
    x = (c - 627e-12) / 10e-12
    z = 2.8e-4 + 2.5e-4 * x - 2e-6 * x**2 - 1e-6 * x**3  # a known cubic, m
    volts = 1000.0 + 3e6 * z  # the command that produced z
    command = np.concatenate([volts[1:], [volts[-1]]])  # answering block k: in force in k+1
    return TubeRun(t=t, index=np.arange(n) * 32 + 31, laser=z, true_capacitance=c,
                   self_sensed=z + rng.normal(0, 1e-6, n), capacitance=c,
                   reference=np.full(n, math.nan), command=command), (c, z)


def test_error_percent_is_rms_over_peak_to_peak():
    ref = np.array([0.0, 1.0, 0.0, 1.0])
    assert math.isclose(error_percent(ref, ref + 0.1), 10.0)
    assert math.isnan(error_percent(np.ones(4), np.ones(4)))  # no range: undefined


def test_calibration_recovers_a_known_cubic():
    run, (c, z) = synthetic_run()
    cal = fit_calibration(run, skip=10.0)
    assert cal.fit_error < 1e-9
    assert np.allclose(cal.model.displacement(c), z, rtol=0, atol=1e-12)
    ff = np.polynomial.Polynomial(cal.feed_forward)
    assert np.allclose(ff(z), 1000.0 + 3e6 * z, rtol=1e-9)
    lo, hi = cal.model.capacitance_range
    assert lo == pytest.approx(617e-12, rel=1e-4) and hi == pytest.approx(637e-12, rel=1e-4)


def test_parameter_file_is_read_back_per_node(tmp_path):
    run, _ = synthetic_run()
    cal = fit_calibration(run, skip=10.0)
    path = write_parameter_file(cal, tmp_path / 'cal.yaml', source='synthetic')
    est = load_params_file(path, 'fft_estimator')
    assert est['model_coefficients'] == list(cal.model.coefficients)
    assert set(load_params_file(path, 'pi_controller')) == {'feed_forward'}
    assert load_params_file(path, 'bench') == {}


@pytest.mark.parametrize('make_args, match', [
    (lambda p: [str(p / 'missing')], 'missing'),
    (lambda p: [str(p), '--skip', '-1'], '--skip'),
])
def test_de_calibrate_refuses_with_one_line(tmp_path, capsys, make_args, match):
    assert calibrate_main(make_args(tmp_path)) == 1
    err = capsys.readouterr().err
    assert err.startswith('de_calibrate: error:') and match in err


def test_de_calibrate_does_not_overwrite(tmp_path, capsys):
    out = tmp_path / 'cal.yaml'
    out.write_text('keep')
    assert calibrate_main([str(tmp_path), '--out', str(out)]) == 1
    assert 'exists' in capsys.readouterr().err and out.read_text() == 'keep'
    assert Path(out).read_text() == 'keep'


def _write_calibration_bag(path, t, c, z, volts):
    """A bag as a calibration run writes it: truth, capacitance and command per block."""
    from rclpy.serialization import serialize_message

    from de_rosbag.writer import BagWriter
    from de_rosbag.typestore import make_typestore
    from de_interfaces.msg import ActuatorCommand
    from de_interfaces.msg import BenchTruth
    from de_interfaces.msg import CapacitanceEstimate

    writer = BagWriter(path, 'mcap', make_typestore())
    for topic, kind in (('/truth', 'BenchTruth'), ('/capacitance', 'CapacitanceEstimate'),
                        ('/command', 'ActuatorCommand')):
        writer.add_topic(topic, f'de_interfaces/msg/{kind}')
    for k, (tk, ck, zk, vk) in enumerate(zip(t, c, z, volts)):
        index = k * 32 + 31
        ns = round(index / 1024.0 * 1e9)
        msgs = {'/truth': BenchTruth(last_index=index, displacement=zk, capacitance=ck),
                '/capacitance': CapacitanceEstimate(last_index=index, capacitance=ck,
                                                    resistance=math.nan),
                '/command': ActuatorCommand(last_index=index, voltage=vk)}
        for topic, msg in msgs.items():
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
            assert writer.write(topic, ns, serialize_message(msg))
    writer.close()


def test_de_calibrate_fits_known_time_constants_from_a_bag(tmp_path, capsys):
    from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
    from de_self_sensing.sensing_model import CubicSensingModel

    cubic = CubicSensingModel(coefficients=(3.0e-4, 2.5e-4, -2.0e-6, -1.0e-6),
                              capacitance_ref=627e-12, capacitance_scale=10e-12)
    true = DynamicSensingModel(static=cubic, time_constants=(1.5, 12.0), gains=(-3e-5, 4e-5))
    index = np.arange(220 * 32) * 32 + 31
    t = index / 1024.0
    x = -0.5 * np.cos(2 * np.pi * 0.01 * t) - 0.5 * np.cos(2 * np.pi * 0.05 * t)
    c = 627e-12 + 10e-12 * x
    z = true.displacement_series(t, c) + np.random.default_rng(0).normal(0, 0.5e-6, t.size)
    _write_calibration_bag(tmp_path / 'bag', t, c, z, 1000.0 + 1000.0 * x)
    out = tmp_path / 'cal.yaml'
    assert calibrate_main([str(tmp_path / 'bag'), '--model', 'dynamic', '--out', str(out)]) == 0
    assert 'dynamic model' in capsys.readouterr().out
    params = load_params_file(out, 'fft_estimator')
    assert params['sensing_model'] == 'dynamic'
    taus = params['model_lowpass_times']
    assert taus[0] == pytest.approx(1.5, rel=0.15) and taus[1] == pytest.approx(12.0, rel=0.15)
    # the static fit of the same bag is the paper's cubic, without rate terms
    assert calibrate_main([str(tmp_path / 'bag'), '--out', str(tmp_path / 'c.yaml')]) == 0
    cubic_params = load_params_file(tmp_path / 'c.yaml', 'fft_estimator')
    assert cubic_params['sensing_model'] == 'cubic'
    assert 'model_lowpass_times' not in cubic_params


def test_de_calibrate_names_the_degree_it_fitted_and_refuses_an_absurd_one(tmp_path, capsys):
    # was: --degree 50 was written as a "cubic model"
    index = np.arange(1600) * 32 + 31  # 50 s, 20 s of them skipped
    t = index / 1024.0
    x = np.sin(2 * np.pi * 0.05 * t)
    c = 627e-12 + 10e-12 * x
    _write_calibration_bag(tmp_path / 'bag', t, c, 3e-4 + 2.5e-4 * x, 1000.0 + 1000.0 * x)
    out = tmp_path / 'cal.yaml'
    assert calibrate_main([str(tmp_path / 'bag'), '--degree', '2', '--out', str(out)]) == 0
    assert 'de_calibrate: degree-2 polynomial model' in capsys.readouterr().out
    assert out.read_text().startswith('# Sensing model degree-2 polynomial z = f(C)')
    assert len(load_params_file(out, 'fft_estimator')['model_coefficients']) == 3
    with pytest.raises(SystemExit):
        calibrate_main([str(tmp_path / 'bag'), '--degree', '50', '--out', str(out)])
    assert "argument --degree: invalid choice: 50" in capsys.readouterr().err


def test_paper_reading_is_a_difference_of_rms_values():
    from de_bringup.analysis.tube import paper_reading_percent

    laser = np.array([1.0, -1.0, 1.0, -1.0])
    assert paper_reading_percent(laser, 0.9 * laser) == pytest.approx(10.0)
    # it ignores lag and sign: a shifted copy has the same RMS, so it reads 0 %
    assert paper_reading_percent(laser, -laser) == 0.0
    assert error_percent(laser, -laser) == pytest.approx(100.0)
