"""
``de_reproduce``: run every scenario of both papers and write ``docs/RESULTS.md``.

The tube runs share one calibration run, made first (:func:`select`); the runs go one after
another or on Dask workers (:mod:`de_bringup.scenarios.batch`); the page
(:mod:`de_bringup.scenarios.results_page`) and, with ``--readme``, the README's results block
(:mod:`de_bringup.scenarios.readme_block`) are written from their result documents. Exit 0
when every check passed, 1 when one failed (the page is written either way), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path
import shutil
import sys

from de_bringup.graph.spec import RunError
from de_bringup.scenarios.batch import Interrupted
from de_bringup.scenarios.batch import run_all
from de_bringup.sweep.engine import jobs
from de_bringup.scenarios.readme_block import readme_summary
from de_bringup.scenarios.readme_block import update_readme
from de_bringup.scenarios.results_page import fmt
from de_bringup.scenarios.results_page import failed_checks
from de_bringup.scenarios.results_page import PAGE
from de_bringup.scenarios.results_page import paper_of
from de_bringup.scenarios.results_page import PAPERS
from de_bringup.scenarios.results_page import results_page
from de_bringup.scenarios.run import checks_line
from de_bringup.scenarios.run import get_scenario
from de_bringup.scenarios.run import SCENARIOS
from de_bringup.scenarios.spec import unit_of
from de_bringup.tools.cli import command_parser


def select(papers: list[str], only: list[str] | None) -> list[str]:
    """Scenario names to run: the papers' scenarios (or ``only``), calibration first."""
    if only:
        unknown = [n for n in only if n not in SCENARIOS]
        if unknown:
            raise RunError(f'unknown scenario(s): {", ".join(unknown)}')
        names = list(only)
    else:
        names = sorted(n for n in SCENARIOS if paper_of(n) in papers)
    calibrations = {get_scenario(n).calibration for n in names if get_scenario(n).calibrated}
    names += [c for c in sorted(calibrations) if c not in names]
    # every calibration run before the runs that use it
    return sorted(names, key=lambda n: (n not in calibrations, paper_of(n) or '', n))


def _figures(bag: Path, name: str, figures: Path) -> list[str]:
    out = []
    for png in sorted(bag.glob('*.png')):
        target = figures / f'{name}__{png.name}'
        shutil.copyfile(png, target)
        out.append(target.name)
    return out


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_reproduce',
        'Run every scenario of both papers (or a subset) and write docs/RESULTS.md '
        'with our numbers beside the papers\', the figures and the parameters. '
        'Exit status: 0 when every check passed, 1 when one failed (the page is '
        'written either way), as for de_scenario.')
    parser.add_argument('--paper', choices=[*PAPERS, 'all'], default='all',
                        help='one paper (or the cross pairings), or all')
    parser.add_argument('--only', nargs='+', metavar='NAME', help='these scenarios only')
    parser.add_argument('--out', type=Path, default=PAGE)
    parser.add_argument('--bags', type=Path, help='directory for the bags '
                                                  '(default: bags/reproduce_DATE_TIME)')
    parser.add_argument('--readme', type=Path, help='also rewrite the results block of this '
                                                    'README')
    parser.add_argument('--json', action='store_true', help='print the collected result.json '
                                                            'documents')
    parser.add_argument('--jobs', type=jobs, default=1,
                        help='scenarios run at once: a local Dask cluster of N workers (the '
                             'engine of de_sweep), each run a process on a DDS domain of its '
                             'own, the calibrations first, then the longest first (by the wall '
                             'times of docs/RESULTS.md); each run\'s output goes to '
                             '<bags>/NAME.log (default: 1, one after the other in this process)')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    papers = list(PAPERS) if args.paper == 'all' else [args.paper]
    stamp = datetime.datetime.now().strftime('%Y%m%d_%H%M%S')
    bags = args.bags or Path('bags') / f'reproduce_{stamp}'
    figures = args.out.parent / 'figures'
    command = 'de_reproduce ' + ' '.join(argv if argv is not None else sys.argv[1:])
    try:
        names = select(papers, args.only)
        if bags.exists():
            raise RunError(f'{bags} exists: choose another --bags')
        bags.mkdir(parents=True)
        figures.mkdir(parents=True, exist_ok=True)
        results: dict[str, dict] = {}
        runs: dict[str, dict] = {}
        calibrations: dict[str, Path] = {}  # calibration scenario -> its parameter file
        for done, (name, document, wall) in enumerate(
                run_all(names, bags, args.jobs, calibrations), start=1):
            bag = bags / name
            results[name] = document
            runs[name] = {'wall': wall, 'bag': str(bag), 'figures': _figures(bag, name, figures)}
            shown = {m: v for m, v in document['metrics'].items() if m in document['paper']}
            failed = [c for c, ok in document['checks'].items() if not ok]
            print(f'[{done}/{len(names)}] {name}: {wall:.1f} s wall; '
                  + (', '.join(f'{m} {fmt(v)} {unit_of(m)} (paper {fmt(document["paper"][m])})'
                               for m, v in shown.items()) or 'no paper numbers')
                  + (f'; checks failed: {", ".join(failed)}' if failed else ''),
                  file=sys.stderr, flush=True)
        results = {n: results[n] for n in names}  # the page in the selection's order
        page = results_page(results, runs, command=command,
                            calibrations=calibrations,
                            figures_dir=figures.name)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(page)
        if args.readme is not None:
            update_readme(args.readme, readme_summary(page))
    except (Interrupted, KeyboardInterrupt):
        print('de_reproduce: interrupted', file=sys.stderr)
        return 130
    except RunError as err:
        print(f'de_reproduce: error: {err}', file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(list(results.values()), indent=2, sort_keys=True))
    print(f'de_reproduce: {len(results)} scenarios; wrote {args.out}'
          + (f' and the results block of {args.readme}' if args.readme else ''))
    print(f'de_reproduce: {checks_line(list(results.values()), name_failed=False)}')
    failed = failed_checks(results)
    if failed:
        # one rule for de_scenario, main and de_reproduce: a failed check exits 1
        print(f'de_reproduce: {len(failed)} check(s) failed (the page says why): '
              + ', '.join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
