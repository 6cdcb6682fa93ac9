"""
``de_bag``: look into a bag of this project: topics and counts, CSV export, PNG plots.

Reads MCAP and SQLite3 bags, segmented ones (recorder ``segment_duration``) as one bag; a
segment left by a killed recorder is skipped with one warning line, and ``de_bag recover``
indexes a segment closed during the kill and salvages the complete chunks of a partially
written MCAP. A missing, empty or broken bag, an unknown topic or field, or an output file
that exists already gives one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import csv
import logging
from pathlib import Path
import sys

from de_bringup.bag_analysis import read_series
from de_bringup.bag_analysis import topic_summary
from de_bringup.bag_io import bag_segments
from de_bringup.bag_io import BagError
from de_bringup.bag_io import recover_bag


def _fresh(path: Path, force: bool) -> Path:
    if path.exists() and not force:
        raise BagError(f'{path} exists already (use --force to overwrite)')
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def cmd_info(args: argparse.Namespace) -> int:
    rows = topic_summary(args.bag)
    width = max([len(t) for t, _, _ in rows] + [5])
    print(f'{"topic":<{width}}  {"messages":>9}  type')
    for topic, msgtype, count in rows:
        print(f'{topic:<{width}}  {count:>9}  {msgtype}')
    segments = bag_segments(args.bag)
    if len(segments) > 1 or any(s.state != 'closed' for s in segments):
        closed = [s for s in segments if s.state == 'closed']
        print(f'\n{len(closed)} closed segment(s)'
              + (f', {len(segments) - len(closed)} skipped' if len(closed) < len(segments)
                 else ''))
        width = max(len(s.name) for s in segments)
        for s in segments:
            if s.state == 'closed':
                span = (f'{s.start_ns * 1e-9:.3f} s + {s.duration_ns * 1e-9:.3f} s'
                        if s.messages else 'empty')
                print(f'  {s.name:<{width}}  {s.messages:>9}  {span}')
            elif s.state == 'unindexed':
                print(f'  {s.name:<{width}}  {"?":>9}  closed, not indexed (de_bag recover)')
            else:
                print(f'  {s.name:<{width}}  {"?":>9}  incomplete: being written when the '
                      'recording stopped')
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    lines = recover_bag(args.bag)
    for line in lines:
        print(f'{args.bag}/{line}')
    if not lines:
        print(f'{args.bag}: nothing to recover')
    return 0


def cmd_csv(args: argparse.Namespace) -> int:
    series = read_series(args.bag, args.topic, args.fields)
    columns = ['t', *args.fields]
    if args.output is None:
        out = sys.stdout
    else:
        out = open(_fresh(args.output, args.force), 'w', newline='')
    try:
        writer = csv.writer(out)
        writer.writerow(columns)
        for row in zip(*(series[c] for c in columns)):
            writer.writerow([repr(float(v)) for v in row])
    finally:
        if out is not sys.stdout:
            out.close()
    if args.output is not None:
        print(f'{args.output}: {len(series["t"])} rows')
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    series = read_series(args.bag, args.topic, args.fields)
    out = _fresh(args.output, args.force)
    fig, axes = plt.subplots(len(args.fields), 1, sharex=True, squeeze=False,
                             figsize=(8, 2.2 * len(args.fields) + 0.6))
    for ax, field in zip(axes[:, 0], args.fields):
        ax.plot(series['t'], series[field], lw=0.8)
        ax.set_ylabel(field)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel('time (s)')
    axes[0, 0].set_title(f'{args.bag} {args.topic}')
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    print(f'{out}: {len(series["t"])} points')
    return 0


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_bag', description='Inspect, export and plot a rosbag2 bag (MCAP or SQLite3).')
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('info', help='topics, types and message counts')
    p.add_argument('bag', type=Path, help='bag directory')
    p.set_defaults(func=cmd_info)
    p = sub.add_parser('recover', help='repair a bag whose recorder was killed: index a closed '
                                       'segment, salvage complete chunks of a partial MCAP')
    p.add_argument('bag', type=Path, help='bag directory')
    p.set_defaults(func=cmd_recover)
    for name, helptext in (('csv', 'export fields of one topic to CSV'),
                           ('plot', 'plot fields of one topic against time to PNG')):
        p = sub.add_parser(name, help=helptext)
        p.add_argument('bag', type=Path, help='bag directory')
        p.add_argument('topic', help='topic, e.g. truth or /act1/current')
        p.add_argument('fields', nargs='+',
                       help='fields (dotted for nested); data of a SampleBlock per sample')
        p.add_argument('-o', '--output', type=Path, required=(name == 'plot'),
                       help='output file' + (' (default: stdout)' if name == 'csv' else ''))
        p.add_argument('--force', action='store_true', help='overwrite an existing output')
        p.set_defaults(func=cmd_csv if name == 'csv' else cmd_plot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    logging.basicConfig(format='de_bag: %(message)s', level=logging.WARNING)
    try:
        return args.func(args)
    except BagError as err:
        print(f'de_bag: error: {err}', file=sys.stderr)
        return 1
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
