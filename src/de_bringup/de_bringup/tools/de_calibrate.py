"""
``de_calibrate``: fit the tube's sensing model z = f(C) from a calibration bag.

Tube paper Sec. III-C, Fig. 6: the self-sensed capacitance of an open-loop 0.05 Hz, 0-2 kV sine
against the laser, ``--model cubic`` or ``dynamic`` (:mod:`de_self_sensing.dynamic_sensing_model`);
with ``command`` also the static feed-forward V(z). Output: a parameter file with ``fft_estimator``
and ``pi_controller`` sections, optionally the Fig. 6 plot.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys

from de_bringup.analysis.calibration import calibrate
from de_rosbag.typestore import BagError
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import refuse_existing
from de_self_sensing.sensing_model import SensingModelError


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_calibrate',
        description='Fit the cubic sensing model z = f(C) (tube Eq. 10, Fig. 6) and the static '
                    'feed-forward V(z) from a calibration bag; write a ROS 2 parameter file.',
        epilog='example: de_calibrate bags/tube_calibration_X --out bags/cal.yaml --plot '
               'bags/fig6.png')
    parser.add_argument('bag', type=Path, help='bag of the calibration run')
    parser.add_argument('--out', type=Path, help='parameter file (default: BAG/calibration.yaml)')
    parser.add_argument('--skip', type=float, default=20.0,
                        help='seconds at the start left out (default: 20, one 0.05 Hz period)')
    parser.add_argument('--degree', type=int, default=3, choices=range(1, 8), metavar='1..7',
                        help='degree of the polynomial z = f(C), 1..7 (default: 3, the paper\'s '
                             'cubic; beyond 7 the fit is ill-conditioned)')
    parser.add_argument('--length', type=float, default=0.110,
                        help='tube length strain refers to, m (default: 0.110)')
    parser.add_argument('--model', choices=['cubic', 'dynamic'], default='cubic',
                        help='cubic: the paper\'s static z = f(C); dynamic: the cubic plus '
                             'low-passed terms of C (creep), time constants chosen by the fit '
                             'error on this bag alone (default: cubic)')
    parser.add_argument('--plot', type=Path, help='also write the Fig. 6 plot (PNG)')
    parser.add_argument('--force', action='store_true', help='overwrite an existing output')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    out = args.out or args.bag / 'calibration.yaml'
    try:
        refuse_existing((out, args.plot), args.force)
        if args.skip < 0.0:
            raise BagError(f'--skip must be >= 0 s, got {args.skip}')
        cal = calibrate(args.bag, out, skip=args.skip, degree=args.degree, length=args.length,
                        plot=args.plot, model=args.model)
    except (BagError, SensingModelError, OSError) as err:
        return fail('de_calibrate', err)
    taus = ('' if cal.kind == 'cubic' else '; time constants ' + ', '.join(
        f'{tau:.4g}' for tau in cal.model.time_constants) + ' s')
    label = (f'{cal.polynomial} model' if cal.kind == 'cubic'
             else f'{cal.kind} model on a {cal.polynomial}')
    print(f'de_calibrate: {label}, {cal.n_points} blocks, fit error '
          f'{cal.fit_error:.3f} %{taus}; C in [{cal.model.capacitance_range[0]:.5g}, '
          f'{cal.model.capacitance_range[1]:.5g}] F; wrote {out}'
          + (f' and {args.plot}' if args.plot else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
