"""
``de_tune``: the kp x ki sweep that chose the improved tube chain's PI gains.

Runs :func:`de_bringup.replica.tube_tune.sweep` (the improved chain on the ROS-free replica of the
lockstep loop, on a tuning reference that is none of the reported rows) and prints the table;
the best point is what ``scenarios_tube.IMPROVED_PI`` uses. ``--jobs N`` splits the grid into N
parts, each with its own calibration, on Dask (:func:`de_bringup.sweep.engine.parallel_map`).
"""

from __future__ import annotations

import argparse
import math
import sys

from de_bringup.replica.tube_tune import format_sweep
from de_bringup.replica.tube_tune import KI_GRID
from de_bringup.replica.tube_tune import KP_GRID
from de_bringup.replica.tube_tune import sweep
from de_bringup.replica.tube_tune import Sweep
from de_bringup.sweep.engine import jobs_arguments
from de_bringup.sweep.engine import parallel_map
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
    jobs_arguments(parser, 'the grid cut into N parts (each with its own calibration), run')
    return parser


def parts(kp_grid: tuple[float, ...], ki_grid: tuple[float, ...],
          jobs: int) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
    """
    The grid as at most ``jobs`` sub-grids (kp values, ki values), cut along the axis that
    leaves the largest part smallest (the ki axis on a tie).
    """
    def cut(values: tuple[float, ...]) -> list[tuple[float, ...]]:
        n = min(jobs, len(values))
        size = math.ceil(len(values) / n)
        return [values[k:k + size] for k in range(0, len(values), size)]

    by_kp = [(kp, ki_grid) for kp in cut(kp_grid)]
    by_ki = [(kp_grid, ki) for ki in cut(ki_grid)]
    largest = [max(len(a) * len(b) for a, b in split) for split in (by_kp, by_ki)]
    return by_kp if largest[0] < largest[1] else by_ki


def sweep_part(part: tuple[tuple[float, ...], tuple[float, ...]]) -> dict:
    """One sub-grid's errors, % by (kp, ki): its own calibration, as :func:`sweep` makes it."""
    return sweep(*part).errors


def parallel_sweep(kp_grid, ki_grid, jobs: int, scheduler: str | None, log) -> Sweep:
    """:func:`sweep` over the grid's :func:`parts` on Dask: the same errors, the same best."""
    def done(_, errors: dict) -> None:
        for (kp, ki), error in errors.items():
            log(f'kp {kp:.3g} V/m, ki {ki:.3g} V/(m s): {error:.3f} %')

    with parallel_map(jobs, scheduler) as pmap:
        found = {}
        for errors in pmap(sweep_part, parts(kp_grid, ki_grid, jobs), on_result=done):
            found.update(errors)
    errors = {(kp, ki): found[(kp, ki)] for kp in kp_grid for ki in ki_grid}
    best = min(errors, key=lambda k: errors[k] if math.isfinite(errors[k]) else math.inf)
    return Sweep(errors=errors, best=best)


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if args.jobs == 1 and args.scheduler is None:
        result = sweep(args.kp, args.ki, log=progress(args.quiet))
    else:
        result = parallel_sweep(args.kp, args.ki, args.jobs, args.scheduler,
                                progress(args.quiet))
    print(format_sweep(result))
    kp, ki = result.best
    print(f'de_tune: best kp {kp:.3g} V/m, ki {ki:.3g} V/(m s): '
          f'{result.errors[result.best]:.3f} % on the tuning reference')
    return 0


if __name__ == '__main__':
    sys.exit(main())
