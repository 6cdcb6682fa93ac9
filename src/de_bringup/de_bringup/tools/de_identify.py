"""
``de_identify``: fit the tube bench's creep and viscosity to the paper's Table II.

Runs :func:`de_bringup.replica.tube_identify.identify` (the paper's method, static cubic calibrated
on the 0.05 Hz sine, on the ROS-free replica of the lockstep loop), prints every evaluation,
the identified values and the Table II errors before and after beside the paper's, and writes
a ROS 2 parameter file for the bench (``de_run --params-file``, ``ros2 run de_hw_sim bench
--ros-args --params-file``) and, with ``--json``, the whole result. Table III and tube Eq. (12) are
not used: they are the held-out validation (``./de reproduce``).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
import sys
import time

import yaml

from de_bringup.replica.tube_identify import HELD_OUT
from de_bringup.replica.tube_identify import Identification
from de_bringup.replica.tube_identify import identify
from de_bringup.replica.tube_identify import IdentifyError
from de_bringup.replica.tube_identify import PARAMETERS
from de_bringup.replica.tube_identify import TABLE_II
from de_bringup.tools.cli import command_line
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import progress
from de_bringup.tools.cli import refuse_existing
from de_bringup.tools.cli import write_json


def format_identification(result: Identification) -> str:
    """The identified values and the before/after Table II, as text."""
    lines = [f'{"parameter":<18}{"start":>12}{"identified":>14}  unit']
    for name, value in result.parameters.items():
        lines.append(f'{name:<18}{result.start[name]:>12.4g}{value:>14.4g}  {PARAMETERS[name]}')
    lines.append('')
    lines.append(f'{"Table II row":<16}{"before %":>10}{"after %":>10}{"paper %":>10}'
                 f'{"after/paper":>13}')
    for key, paper in TABLE_II.items():
        lines.append(f'{key:<16}{result.before[key]:>10.3f}{result.after[key]:>10.3f}'
                     f'{paper:>10.3g}{result.after[key] / paper:>13.2f}')
    lines.append(f'cost (sum of log(ours/paper)^2): {result.cost_before:.4f} -> '
                 f'{result.cost_after:.4f} in {result.evaluations} evaluations')
    if result.held_out_after:
        lines.append('')
        lines.append(f'{"held out (paper method)":<24}{"start %":>9}{"identified %":>14}'
                     f'{"paper %":>9}')
        for key, paper in HELD_OUT.items():
            lines.append(f'{key:<24}{result.held_out_before[key]:>9.3f}'
                         f'{result.held_out_after[key]:>14.3f}{paper:>9.3g}')
    return '\n'.join(lines)


def write_parameter_file(result: Identification, path: Path, *, command: str) -> Path:
    """The identified values as the bench's ``tube_*`` parameters (a ROS 2 parameter file)."""
    params = {f'tube_{name}': float(value) for name, value in result.parameters.items()}
    header = (f'# Tube bench parameters identified from Table II of 000_5ecb031110125d4a.txt by\n'
              f'# `{command}`: cost {result.cost_before:.4f} -> {result.cost_after:.4f}.\n')
    path.write_text(header + yaml.safe_dump({'/**/bench': {'ros__parameters': params}},
                                            sort_keys=True))
    return path


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_identify',
        description='Fit the tube bench\'s creep modulus and dashpots (and optionally the set '
                    'modulus) to the five Table II errors of the paper under its own method; '
                    'write a bench parameter file and print the before/after table.',
        epilog='example: de_identify --out bags/tube_identified.yaml --json bags/ident.json')
    parser.add_argument('--parameters', default='creep_modulus,axial_viscosity,hoop_viscosity',
                        help='comma-separated names to fit, from: ' + ', '.join(PARAMETERS)
                        + ' (default: the creep modulus and both dashpots; the set modulus '
                        'also sets the 2 kV stroke and so the ranges the errors are taken '
                        'over, see tube_identify.py)')
    parser.add_argument('--max-evaluations', type=int, default=90,
                        help='bench evaluations (about 3 s each; default: 90)')
    parser.add_argument('--out', type=Path, default=Path('bags/tube_identified.yaml'),
                        help='bench parameter file to write (default: bags/tube_identified.yaml)')
    parser.add_argument('--json', type=Path, help='also write the whole result as JSON')
    parser.add_argument('--force', action='store_true', help='overwrite existing outputs')
    parser.add_argument('--no-validate', action='store_true',
                        help='skip the held-out rows (Table III, tube Eq. 12) on both benches')
    parser.add_argument('--quiet', action='store_true', help='no line per evaluation')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    names = tuple(n.strip() for n in args.parameters.split(',') if n.strip())
    try:
        refuse_existing((args.out, args.json), args.force)
    except OSError as err:
        return fail('de_identify', err)
    start = time.monotonic()
    try:
        result = identify(names, max_evaluations=args.max_evaluations,
                          validate=not args.no_validate, log=progress(args.quiet))
    except IdentifyError as err:
        return fail('de_identify', err)
    try:
        write_parameter_file(result, args.out,
                             command=' '.join(command_line('de_identify', argv)))
        if args.json is not None:
            write_json(args.json, dataclasses.asdict(result))
    except OSError as err:
        return fail('de_identify', err)
    print(format_identification(result))
    print(f'de_identify: {time.monotonic() - start:.0f} s; wrote {args.out}'
          + (f' and {args.json}' if args.json else ''))
    return 0


if __name__ == '__main__':
    sys.exit(main())
