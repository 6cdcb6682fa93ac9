"""
``de_identify``: fit a bench's unknown parameters to the paper's numbers, on a ROS-free replica.

* ``de_identify [OPTIONS]``: the tube bench's creep modulus and viscosities from the tube
  paper's Table II (:func:`de_bringup.replica.tube_identify.identify`, the paper's method);
  writes a ROS 2 parameter file for the bench and, with ``--json``, the whole result. Table
  III and tube Eq. 12 stay held out (``./de reproduce``).
* ``de_identify converter [OPTIONS]``: the flyback's turns ratio ``n`` from the stack paper's
  Fig. 9 cut-offs (:func:`identify_converter`): a golden-section search in ``log n`` of the
  sum of ``log(ours / paper)^2`` over the three sensor-based ``stack_fig9_*_sensor`` rows; the
  self-sensing Fig. 9 and the Fig. 8 rows held out. Why Fig. 9 identifies ``n``:
  docs/STACK.md, "The converter identified from Fig. 9".

``--jobs N`` (or ``--scheduler``) runs on Dask (:func:`de_bringup.sweep.engine.parallel_map`)
what needs no result of another: the tube fit's held-out rows of both benches, the
converter's rows of one evaluation and its held-out rows; the searches stay sequential.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
import sys
import time
from typing import Callable

import numpy as np
import yaml

from de_bringup.analysis.stack import cutoff_frequency
from de_bringup.replica import stack_loop
from de_bringup.scenarios.stack_energy import FIG8_PAPER_STD
from de_bringup.scenarios.stack_energy import fig8_energy_steps
from de_bringup.scenarios.stack_energy import FIG9_PAPER_CUTOFF
from de_bringup.scenarios.stack_energy import fig9_energy_sweep
from de_bringup.scenarios.stack_rig import CONTROLLERS

from de_bringup.replica.tube_identify import held_out
from de_bringup.replica.tube_identify import HELD_OUT
from de_bringup.replica.tube_identify import Identification
from de_bringup.replica.tube_identify import identify
from de_bringup.replica.tube_identify import IdentifyError
from de_bringup.replica.tube_identify import PARAMETERS
from de_bringup.replica.tube_identify import TABLE_II
from de_bringup.sweep.engine import jobs_arguments
from de_bringup.sweep.engine import parallel_map
from de_bringup.tools.cli import command_line
from de_bringup.tools.cli import command_parser
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import progress
from de_bringup.tools.cli import refuse_existing
from de_bringup.tools.cli import write_json
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.tube import TubeConfig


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
    """The fit as a ROS 2 parameter file, an ``ekf_estimator`` section (+ ``extra``)."""
    params = {f'tube_{name}': float(value) for name, value in result.parameters.items()}
    header = (f'# Tube bench parameters identified from Table II of 000_5ecb031110125d4a.txt by\n'
              f'# `{command}`: cost {result.cost_before:.4f} -> {result.cost_after:.4f}.\n')
    path.write_text(header + yaml.safe_dump({'/**/bench': {'ros__parameters': params}},
                                            sort_keys=True))
    return path


# -- the converter: the turns ratio from the Fig. 9 cut-offs -------------------------------

#: The Fig. 9 rows (stack_fig9_<row>_sensor) whose cut-offs the paper gives (Section 5.3).
CONVERTER_ROWS = tuple(sorted(FIG9_PAPER_CUTOFF))
#: The default bracket of the search, 1 (the power ~ 1 / n: 0.5 to 2 x today's cut-offs).
CONVERTER_BRACKET = (1500.0, 4000.0)


def _converter(turns_ratio: float) -> FlybackConfig:
    """Today's converter with the turns ratio ``turns_ratio``."""
    return dataclasses.replace(FlybackConfig(), turns_ratio=float(turns_ratio))


def fig9_row(run: tuple[str, str, float]) -> dict[str, float]:
    """One Fig. 9 run (row, feedback, turns ratio) on the replica: cut-off Hz, gain peak dB."""
    row, feedback, turns_ratio = run
    scenario = fig9_energy_sweep(row, feedback)
    spec = stack_loop.spec_from_nodes(scenario.nodes, scenario.duration,
                                      flyback=_converter(turns_ratio))
    freqs, gains, _ = stack_loop.fig9_bode(stack_loop.run_loop(spec), spec.waveform)
    finite = gains[np.isfinite(gains)]
    return {'cutoff_frequency': cutoff_frequency(freqs, gains),
            'gain_peak': float(np.max(finite)) if finite.size else math.nan}


def fig9_rows(turns_ratio: float, feedback: str, pmap=None) -> dict[str, dict[str, float]]:
    """The three Fig. 9 runs at ``turns_ratio`` (``pmap``: a :func:`parallel_map`'s map)."""
    runs = [(row, feedback, turns_ratio) for row in CONVERTER_ROWS]
    return dict(zip(CONVERTER_ROWS, (pmap or _here)(fig9_row, runs)))


def fig8_row(run: tuple[str, str, float]) -> float:
    """One Fig. 8 energy spread (row, feedback, turns ratio; stack_fig8_*, blocked), mJ."""
    row, feedback, turns_ratio = run
    scenario = fig8_energy_steps(row, feedback)
    spec = stack_loop.spec_from_nodes(scenario.nodes, scenario.duration,
                                      flyback=_converter(turns_ratio))
    return stack_loop.fig8_energy_std(stack_loop.run_loop(spec))


def fig8_rows(turns_ratio: float, pmap=None) -> dict[str, float]:
    """The six Fig. 8 energy spreads (stack_fig8_<row>_<feedback>, blocked) at n, mJ."""
    runs = [(row, feedback, turns_ratio) for row in CONTROLLERS for feedback in ('sensor', 'ekf')]
    return {f'{row}_{feedback}': value
            for (row, feedback, _), value in zip(runs, (pmap or _here)(fig8_row, runs))}


def _here(function, items) -> list:
    return [function(item) for item in items]


def converter_objective(cutoffs: dict[str, float]) -> float:
    """Least squares in log frequency: the sum over the rows of log(ours / paper)^2."""
    paper = FIG9_PAPER_CUTOFF
    return float(sum(math.log(cutoffs[row] / paper[row]) ** 2 for row in CONVERTER_ROWS))


def golden_section(cost: Callable[[float], float], low: float, high: float,
                   tolerance: float) -> float:
    """
    The minimiser of ``cost`` in ``[low, high]`` to ``tolerance`` (IdentifyError: not bracketed).
    """
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = low, high
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = cost(c), cost(d)
    ends = (cost(low), cost(high))
    if min(fc, fd) >= min(ends):
        msg = (f'the bracket [{low:.6g}, {high:.6g}] does not hold the minimum (cost at its '
               f'ends {ends[0]:.4g}, {ends[1]:.4g}; inside {min(fc, fd):.4g}): widen it')
        raise IdentifyError(msg)
    while b - a > tolerance:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = cost(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = cost(d)
    return c if fc < fd else d


@dataclasses.dataclass(frozen=True)
class ConverterIdentification:
    """
    :func:`identify_converter`'s result: ``turns_ratio`` (rounded to ``step``), ``optimum``,
    ``start`` (today's n), ``evaluations`` (n, cost, cut-offs Hz), the Fig. 9 rows and cost
    ``before`` and ``after``, the held-out rows at both (Fig. 9 Hz, dB; Fig. 8 mJ).
    """

    turns_ratio: float
    optimum: float
    start: float
    evaluations: list[tuple[float, float, dict[str, float]]]
    before: dict[str, dict[str, float]]
    after: dict[str, dict[str, float]]
    cost_before: float
    cost_after: float
    held_out_before: dict[str, dict[str, float] | float] = dataclasses.field(
        default_factory=dict)
    held_out_after: dict[str, dict[str, float] | float] = dataclasses.field(
        default_factory=dict)


def _cutoffs(rows: dict[str, dict[str, float]]) -> dict[str, float]:
    return {row: rows[row]['cutoff_frequency'] for row in CONVERTER_ROWS}


def _held_out(turns_ratio: float, pmap=None) -> dict[str, dict[str, float] | float]:
    out: dict[str, dict[str, float] | float] = {
        f'fig9_{row}_ekf': values
        for row, values in fig9_rows(turns_ratio, 'ekf', pmap).items()}
    out.update({f'fig8_{key}': value for key, value in fig8_rows(turns_ratio, pmap).items()})
    return out


def identify_converter(bracket: tuple[float, float] = CONVERTER_BRACKET, *,
                       tolerance: float = 0.01, step: float = 10.0, validate: bool = True,
                       rows: Callable[[float], dict[str, dict[str, float]]] | None = None,
                       log: Callable[[str], None] = lambda line: None, pmap=None
                       ) -> ConverterIdentification:
    """
    The turns ratio fitted to Fig. 9's cut-offs: golden section over ``bracket`` to ``tolerance``
    in log n, rounded to ``step``; ``rows``: n -> the rows (default the replica's), ``validate``:
    the held-out rows too; ``pmap``: the replica runs of one step on Dask (:func:`parallel_map`).
    :raises IdentifyError: a bad bracket, tolerance or step.
    """
    low, high = bracket
    if not (0.0 < low < high and math.isfinite(high)):
        raise IdentifyError(f'bracket must be 0 < low < high, got {bracket!r}')
    if not (tolerance > 0.0 and step > 0.0):
        raise IdentifyError(f'tolerance and step must be > 0, got {tolerance!r}, {step!r}')
    rows = rows if rows is not None else (lambda n: fig9_rows(n, 'sensor', pmap))
    start = FlybackConfig().turns_ratio
    cache: dict[float, tuple[float, dict[str, dict[str, float]]]] = {}

    def evaluate(n: float) -> tuple[float, dict[str, dict[str, float]]]:
        if n not in cache:
            values = rows(n)
            cache[n] = (converter_objective(_cutoffs(values)), values)
            log(f'evaluation {len(cache):2d}: n {n:8.1f} -> cost {cache[n][0]:.5f} ('
                + ', '.join(f'{k} {v:.1f}' for k, v in _cutoffs(values).items()) + ' Hz)')
        return cache[n]

    optimum = math.exp(golden_section(lambda x: evaluate(math.exp(x))[0], math.log(low),
                                      math.log(high), tolerance))
    identified = round(optimum / step) * step
    cost_before, before = evaluate(start)
    cost_after, after = evaluate(identified)
    result = ConverterIdentification(
        turns_ratio=identified, optimum=optimum, start=start,
        evaluations=[(n, c, _cutoffs(v)) for n, (c, v) in cache.items()], before=before,
        after=after, cost_before=cost_before, cost_after=cost_after)
    if not validate:
        return result
    log(f'held out (never in the fit): self-sensing Fig. 9 and Fig. 8 at n {start:g} and '
        f'{identified:g}')
    return dataclasses.replace(result, held_out_before=_held_out(start, pmap),
                               held_out_after=_held_out(identified, pmap))


def format_converter(result: ConverterIdentification) -> str:
    """The identified turns ratio, the fitted and the held-out rows before and after, as text."""
    paper = FIG9_PAPER_CUTOFF
    lines = [f'turns ratio n: {result.start:g} -> {result.turns_ratio:g} (search optimum '
             f'{result.optimum:.1f}, {len(result.evaluations)} evaluations); cost (sum of '
             f'log(ours/paper)^2) {result.cost_before:.4f} -> {result.cost_after:.4f}', '',
             f'{"Fig. 9 sensor-based (fitted)":<34}{"before Hz":>10}{"after Hz":>10}'
             f'{"paper Hz":>10}{"residual %":>12}']
    for row in CONVERTER_ROWS:
        b, a = (r[row]['cutoff_frequency'] for r in (result.before, result.after))
        lines.append(f'{"stack_fig9_" + row + "_sensor":<34}{b:>10.1f}{a:>10.1f}'
                     f'{paper[row]:>10.0f}{(a / paper[row] - 1.0) * 100.0:>+12.1f}')
    if result.held_out_after:
        lines += ['', f'{"held out":<34}{"before":>10}{"after":>10}{"paper":>10}  unit']
        fig8_paper = FIG8_PAPER_STD
        for key, after in result.held_out_after.items():
            before = result.held_out_before[key]
            if isinstance(after, dict):  # a self-sensing Fig. 9 row
                row = key.split('_')[1]
                lines.append(f'{"stack_" + key + " cut-off":<34}'
                             f'{before["cutoff_frequency"]:>10.1f}'
                             f'{after["cutoff_frequency"]:>10.1f}{paper[row]:>10.0f}  Hz')
                # Section 5.3: self-sensing peaks of about 5 dB at 8 A, suppressed at 4 A
                peak = 'none' if row == '2pc4' else '~5'
                lines.append(f'{"stack_" + key + " gain peak":<34}{before["gain_peak"]:>10.2f}'
                             f'{after["gain_peak"]:>10.2f}{peak:>10}  dB')
            else:
                _, row, feedback = key.split('_')
                printed = fig8_paper.get((row, feedback))
                lines.append(f'{"stack_" + key + " energy_std":<34}{before:>10.4f}'
                             f'{after:>10.4f}{printed if printed else "-":>10}  mJ')
    return '\n'.join(lines)


def converter_main(args: argparse.Namespace, prog: str) -> int:
    """``de_identify converter``: run the fit, print it, write the JSON if asked."""
    try:
        refuse_existing((args.json,), args.force)
    except OSError as err:
        return fail(prog, err)
    start = time.monotonic()
    try:
        with parallel_map(args.jobs, args.scheduler) as pmap:
            result = identify_converter(tuple(args.bracket), tolerance=args.tolerance,
                                        step=args.step, validate=not args.no_validate,
                                        log=progress(args.quiet), pmap=pmap)
    except IdentifyError as err:
        return fail(prog, err)
    if args.json is not None:
        try:
            write_json(args.json, dataclasses.asdict(result))
        except OSError as err:
            return fail(prog, err)
    print(format_converter(result))
    print(f'{prog}: {time.monotonic() - start:.0f} s'
          + (f'; wrote {args.json}' if args.json else ''))
    return 0


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_identify',
        'Fit the tube bench\'s creep modulus and dashpots (and optionally the set '
        'modulus) to the five Table II errors of the paper under its own method; '
        'write a bench parameter file and print the before/after table. With the '
        'subcommand converter: the stack bench\'s flyback turns ratio from the '
        'Fig. 9 cut-offs instead (de_identify converter --help).',
        'de_identify --out bags/tube_identified.yaml --json bags/ident.json')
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
    jobs_arguments(parser, 'the held-out rows of both benches run at once')
    fits = parser.add_subparsers(dest='fit', metavar='converter', title='subcommand')
    converter = fits.add_parser(
        'converter', help='the stack converter\'s turns ratio from Fig. 9 (see its --help)',
        description='Fit the flyback converter\'s turns ratio n (FlybackConfig.turns_ratio) '
                    'to the three sensor-based Fig. 9 cut-offs of the stack paper (about '
                    '200 / 400 / 400 Hz for 2PC 4 A / 2PC 8 A / 3PC), least squares in log '
                    'frequency, by a golden-section search in log n on the ROS-free replica of '
                    'the stack loop (~3 s per evaluation); then the held-out rows: the '
                    'self-sensing Fig. 9 cut-offs and the Fig. 8 energy spreads, at today\'s '
                    'and at the identified n.',
        epilog='example: de_identify converter --json bags/converter.json')
    converter.add_argument('--bracket', type=float, nargs=2, metavar=('LOW', 'HIGH'),
                           default=list(CONVERTER_BRACKET),
                           help='turns ratios the minimum lies between (default: %(default)s)')
    converter.add_argument('--tolerance', type=float, default=0.01,
                           help='final bracket width in log n (default: %(default)s, 1 %%)')
    converter.add_argument('--step', type=float, default=10.0,
                           help='round the identified n to a multiple of this '
                                '(default: %(default)s)')
    converter.add_argument('--json', type=Path, help='also write the whole result as JSON')
    converter.add_argument('--force', action='store_true', help='overwrite an existing --json')
    converter.add_argument('--no-validate', action='store_true',
                           help='skip the held-out rows (self-sensing Fig. 9, Fig. 8)')
    converter.add_argument('--quiet', action='store_true', help='no line per evaluation')
    jobs_arguments(converter, 'the replica runs of one step (3 per evaluation, 9 per held-out '
                              'bench) run at once')
    return parser


def identify_tube(names: tuple[str, ...], args: argparse.Namespace) -> Identification:
    """The tube fit; with ``--jobs`` / ``--scheduler`` its held-out rows of both benches on Dask."""
    log = progress(args.quiet)
    if args.no_validate or (args.jobs == 1 and args.scheduler is None):
        return identify(names, max_evaluations=args.max_evaluations,
                        validate=not args.no_validate, log=log)
    result = identify(names, max_evaluations=args.max_evaluations, validate=False, log=log)
    log('held-out validation (Table III, tube Eq. 12; never in the fit): start and identified '
        'bench, on Dask')
    with parallel_map(args.jobs, args.scheduler) as pmap:
        before, after = pmap(held_out, [TubeConfig(), result.tube()])
    return dataclasses.replace(result, held_out_before=before, held_out_after=after)


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    if args.fit == 'converter':
        given = sys.argv[1:] if argv is None else argv
        if given[0] != 'converter':
            return fail('de_identify', 'options before converter belong to the tube fit; '
                                       'give the converter\'s after it')
        return converter_main(args, 'de_identify converter')
    names = tuple(n.strip() for n in args.parameters.split(',') if n.strip())
    try:
        refuse_existing((args.out, args.json), args.force)
    except OSError as err:
        return fail('de_identify', err)
    start = time.monotonic()
    try:
        result = identify_tube(names, args)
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
