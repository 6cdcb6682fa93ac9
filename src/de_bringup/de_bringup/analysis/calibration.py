"""
A tube calibration from its bag to a ROS 2 parameter file (no rclpy here).

The fit itself (tube Eq. 10, or the rate-aware model) is :func:`de_bringup.analysis.tube.
fit_calibration`; this module reads the bag, fits, and writes the file that ``fft_estimator``
(``model_*``) and ``pi_controller`` (``feed_forward``) take with ``--params-file``.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from de_bringup.analysis.tube import Calibration
from de_bringup.analysis.tube import fit_calibration
from de_bringup.analysis.tube import load_tube_run
from de_bringup.analysis.tube import plot_calibration


def write_parameter_file(calibration: Calibration, path: Path, *, source: str) -> Path:
    """The fit as a ROS 2 parameter file, an ``ekf_estimator`` section (+ ``extra``)."""
    doc = {f'/**/{node}': {'ros__parameters': params}
           for node, params in calibration.parameters().items()}
    curve = calibration.polynomial
    eq10 = '(tube Eq. 10)' if curve == 'cubic' else '(tube Eq. 10 is a cubic)'
    kind = (f'{curve} z = f(C) {eq10}' if calibration.kind == 'cubic' else
            f'rate-aware z = {curve}(x) + sum g_j (x_j - x), low-pass time constants '
            + ', '.join(f'{tau:.4g}' for tau in calibration.model.time_constants) + ' s')
    header = (f'# Sensing model {kind} and feed-forward V(z), fitted by de_calibrate\n'
              f'# from {source}: {calibration.n_points} blocks, fit error '
              f'{calibration.fit_error:.3f} % RMS of the displacement range.\n')
    path.write_text(header + yaml.safe_dump(doc, sort_keys=True))
    return path


def calibrate(bag: Path, out: Path, *, skip: float, degree: int, length: float,
              plot: Path | None = None, model: str = 'cubic') -> Calibration:
    """Fit and write; returns the calibration. Raises BagError or SensingModelError."""
    run = load_tube_run(bag)
    calibration = fit_calibration(run, skip, degree=degree, length=length, model=model)
    write_parameter_file(calibration, out, source=str(bag))
    if plot is not None:
        plot_calibration(run, calibration, skip, plot)
    return calibration
