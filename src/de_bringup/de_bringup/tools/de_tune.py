"""
``de_tune``: the kp x ki sweep that chose the improved tube chain's PI gains.

Runs :func:`de_bringup.replica.tube_tune.sweep` (the improved chain on the ROS-free replica of the
lockstep loop, on a tuning reference that is none of the reported rows) and prints the table;
the best point is what ``scenarios_tube.IMPROVED_PI`` uses.
"""

from __future__ import annotations

import argparse
import sys

from de_bringup.replica.tube_tune import format_sweep
from de_bringup.replica.tube_tune import KI_GRID
from de_bringup.replica.tube_tune import KP_GRID
from de_bringup.replica.tube_tune import sweep
from de_bringup.tools.cli import command_parser
from de_bringup.tools.cli import progress


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(',') if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected comma-separated numbers, got {text!r}')
    if not values or not all(v > 0.0 for v in values):
        raise argparse.ArgumentTypeError(f'expected positive numbers, got {text!r}')
    return values


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_tune',
        'Sweep the PI gains of the improved tube chain (rate-aware model, '
        'feed-forward, one-block preview) on a tuning reference (0.4 mm +- 0.08 mm '
        'at 0.03 Hz +- 0.04 mm at 0.08 Hz) and print the error table, %.')
    parser.add_argument('--kp', type=_floats, default=KP_GRID,
                        help='kp values, V/m, comma-separated (default: %(default)s)')
    parser.add_argument('--ki', type=_floats, default=KI_GRID,
                        help='ki values, V/(m s), comma-separated (default: %(default)s)')
    parser.add_argument('--quiet', action='store_true', help='no line per point')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    result = sweep(args.kp, args.ki, log=progress(args.quiet))
    print(format_sweep(result))
    kp, ki = result.best
    print(f'de_tune: best kp {kp:.3g} V/m, ki {ki:.3g} V/(m s): '
          f'{result.errors[result.best]:.3f} % on the tuning reference')
    return 0


if __name__ == '__main__':
    sys.exit(main())
