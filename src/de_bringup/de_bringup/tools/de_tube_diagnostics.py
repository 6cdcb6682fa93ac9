"""
``de_tube_diagnostics``: the tube measurements docs/TUBE.md's "where and why we miss" quotes.

On the ROS-free replica of the lockstep loop (:mod:`de_bringup.replica.tube_loop`): (1) the
estimate-age floor of Table II at 0.1 Hz (the laser against itself one block earlier, error %
of its range); (2) a third time constant in the rate-aware model, its Table II errors at 0.02
and 0.1 Hz; (3) a bench's step response: the time a 1.5 kV step takes to 63 % of its final
elongation, today's tube and the identified one (``docs/tube_identification.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
import sys

import numpy as np

from de_bringup.analysis.tube import error_percent
from de_bringup.analysis.tube import self_sensing_error
from de_bringup.replica.tube_loop import LoopSpec
from de_bringup.replica.tube_loop import run_loop
from de_bringup.replica.tube_loop import SAMPLE_RATE
from de_bringup.replica.tube_tune import CALIBRATION_DRIVE
from de_bringup.tools.cli import fail
from de_controllers.waveforms import PeriodicWaveform
from de_hw_sim.tube import TubeConfig
from de_self_sensing.dynamic_sensing_model import fit_dynamic_model

SHORT_GRID = (0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0)  # s, with lead-like taus


def age_floor(frequency: float = 0.1, periods: int = 6) -> float:
    """Laser vs the laser one block earlier, % of its range, after the first period."""
    run = run_loop(LoopSpec(setpoint=PeriodicWaveform('sine', 0.0, 2000.0, frequency).value,
                            duration=periods / frequency, seed=1))
    laser = run.laser[run.after(1.0 / frequency)]
    return error_percent(laser[1:], laser[:-1])


def three_time_constants() -> tuple[tuple[float, ...], dict[float, float]]:
    """A 3-tau rate-aware model on the multi-sine calibration; its Table II 0.02 / 0.1 Hz, %."""
    cal = run_loop(LoopSpec(setpoint=CALIBRATION_DRIVE.value, duration=220.0, seed=0))
    ok = np.isfinite(cal.capacitance)
    model = fit_dynamic_model(cal.index[ok] / SAMPLE_RATE, cal.capacitance[ok], cal.laser[ok],
                              fit_mask=cal.t[ok] > 20.0, n_time_constants=3,
                              grid=SHORT_GRID).model
    errors = {}
    for frequency, periods in ((0.02, 3), (0.1, 6)):
        run = run_loop(LoopSpec(setpoint=PeriodicWaveform('sine', 0.0, 2000.0, frequency).value,
                                duration=periods / frequency, seed=1, model=model))
        errors[frequency] = self_sensing_error(run, 1.0 / frequency)
    return model.time_constants, errors


def step_time(tube: TubeConfig, voltage: float = 1500.0, duration: float = 60.0) -> float:
    """Time a ``voltage`` step takes to 63 % of the elongation at ``duration``, s."""
    run = run_loop(LoopSpec(setpoint=lambda t: np.where(t > 0.0, voltage, 0.0),
                            duration=duration, seed=0, tube=tube))
    return float(run.t[np.argmax(run.laser > 0.63 * run.laser[-1])])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='de_tube_diagnostics', description=__doc__.split(
        '\n\n')[0].strip(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--identification', type=Path,
                        default=Path('docs/tube_identification.json'),
                        help='de_identify --json result for the step of the fitted bench')
    args = parser.parse_args(argv)
    try:
        fitted = identified_parameters(args.identification, parser.get_default('identification'))
    except ValueError as err:
        return fail('de_tube_diagnostics', err)
    print(f'estimate-age floor at 0.1 Hz: {age_floor():.3f} % of the range')
    taus, errors = three_time_constants()
    print('three time constants ' + ', '.join(f'{t:.3g}' for t in taus) + ' s: Table II '
          + ', '.join(f'{f:g} Hz {e:.3f} %' for f, e in errors.items()))
    print(f'1.5 kV step to 63 %: today\'s tube {step_time(TubeConfig()):.3f} s', end='')
    if fitted is not None:
        tube = dataclasses.replace(TubeConfig(), **fitted)
        print(f', identified tube {step_time(tube):.3f} s')
    else:
        print(f' ({args.identification} not found: no identified tube)')
    return 0


def identified_parameters(path: Path, default: Path) -> dict | None:
    """A ``de_identify --json`` file's tube parameters (None: absent); ValueError if bad."""
    if not path.exists() and path == default:
        return None
    if not path.is_file():
        what = 'does not exist' if not path.exists() else 'is not a regular file'
        raise ValueError(f'--identification {path} {what}')
    try:
        with open(path, 'rb') as stream:
            text = stream.read((1 << 20) + 1)
        if len(text) > 1 << 20:
            raise ValueError('larger than 1 MiB')
        fitted = json.loads(text)['parameters']
        fields = {f.name for f in dataclasses.fields(TubeConfig)}
        if not (isinstance(fitted, dict) and set(fitted) <= fields):
            raise ValueError(f'parameters must be a mapping of TubeConfig fields, got '
                             f'{str(fitted)[:60]}')
    except (OSError, ValueError, KeyError, TypeError) as err:
        reason = f'no {err}' if isinstance(err, KeyError) else str(err).splitlines()[0]
        raise ValueError(f'--identification {path}: {reason}') from None
    return fitted


if __name__ == '__main__':
    sys.exit(main())
