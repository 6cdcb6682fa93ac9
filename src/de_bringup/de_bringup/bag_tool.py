"""
``de_bag``: look into a bag of this project: topics and counts, CSV export, PNG plots.

Reads MCAP and SQLite3 bags, segmented ones (recorder ``segment_duration``) as one bag; a
segment left by a killed recorder is skipped with one warning line. ``de_bag recover BAG``
writes every message it can read from one bag directory (the closed segments, what a killed
recorder left, a torn MCAP up to the tear) into a new bag ``BAG_recovered`` beside it (or
``-o DIR``), and never changes the original. A missing, empty or broken bag, an unknown topic
or field, or an output that exists already gives one line on stderr and exit status 1.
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
    """An output file to write: refused if it exists (without ``force``) or is a directory."""
    if path.is_dir():
        raise BagError(f'{path} is a directory: give the output file')
    if path.exists() and not force:
        raise BagError(f'{path} exists already (use --force to overwrite)')
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:
        raise BagError(f'{path}: {blocking} is a file, not a folder')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:  # no permission, /sys, read-only
        raise BagError(f'{path}: cannot create its folder ({err.strerror or err})') from None
    return path


def _cannot_write(path: Path, err: OSError) -> BagError:
    return BagError(f'{path}: cannot write it ({err.strerror or err})')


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


def _size(n: int) -> str:
    return '?' if n < 0 else str(n)


def cmd_recover(args: argparse.Namespace) -> int:
    result = recover_bag(args.bag, args.output, args.force)
    if result.output is None:
        print(f'{args.bag}: complete and readable ({len(result.files)} segment(s), '
              f'{result.messages} message(s)); nothing written')
        return 0
    print(f'{args.bag}: recovered {result.messages} message(s) into {result.output}')
    width = max([len(t) for t in result.topics] + [5])
    print(f'  {"topic":<{width}}  {"messages":>9}')
    for topic, count in sorted(result.topics.items()):
        print(f'  {topic:<{width}}  {count:>9}')
    width = max([len(f.name) for f in result.files] + [7])
    print(f'  {"segment":<{width}}  {"state":<10}  {"messages":>9}  {"listed":>9}  '
          f'{"unreadable bytes":>16}')
    for f in result.files:
        listed = str(f.listed) if f.listed >= 0 else '-'
        print(f'  {f.name:<{width}}  {f.state:<10}  {f.messages:>9}  {listed:>9}  '
              f'{_size(f.unreadable):>16}' + (f'  {f.note}' if f.note else ''))
    bad = [f for f in result.files if f.note or f.unreadable]
    known = sum(f.unreadable for f in bad if f.unreadable > 0)
    if bad:
        line = (f'not read: {len(bad)} of {len(result.files)} segment(s) in part or whole, '
                f'{known} byte(s)' + (' and an unknown part of an SQLite3 file'
                                      if any(f.unreadable < 0 for f in bad) else ''))
    else:
        line = f'every segment read whole ({len(result.files)})'
    if result.listed >= 0:
        line += f'; metadata.yaml lists {result.listed} message(s): {result.lost} lost'
        if result.unlisted:
            line += f', {result.unlisted} more from segment(s) it does not list'
    else:
        line += '; no readable metadata.yaml, so the number lost is not known'
    print(line)
    if result.note:
        print(f'note: {result.note}')
    return 0


def _write_csv(out, columns: list[str], rows) -> None:
    writer = csv.writer(out)
    writer.writerow(columns)
    for row in rows:
        writer.writerow([repr(float(v)) for v in row])


def cmd_csv(args: argparse.Namespace) -> int:
    series = read_series(args.bag, args.topic, args.fields)
    columns = ['t', *args.fields]
    rows = zip(*(series[c] for c in columns))
    if args.output is None:
        _write_csv(sys.stdout, columns, rows)
    else:
        path = _fresh(args.output, args.force)
        try:
            with open(path, 'w', newline='') as out:
                _write_csv(out, columns, rows)
        except OSError as err:
            raise _cannot_write(path, err) from None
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
    try:
        fig.savefig(out, dpi=120)
    except OSError as err:
        raise _cannot_write(out, err) from None
    except ValueError as err:  # a suffix matplotlib has no writer for
        raise BagError(f'{out}: {err}') from None
    finally:
        plt.close(fig)
    print(f'{out}: {len(series["t"])} points')
    return 0


RECOVER_HELP = """\
Recover the messages of one bag directory into a new, complete bag.

BAG must be one bag directory: metadata.yaml and/or storage files (.mcap, .db3) directly
inside, or the segment directory (BAG_K/BAG_K.mcap) a killed recorder leaves. A missing path,
a file, a directory that is no bag, a folder of bags or a bag with other bags inside is
refused with one line on stderr and exit status 1, touching nothing.

The original is never changed: nothing in BAG is written, moved or deleted. Every message
that can be read is read, in segment order: the files metadata.yaml lists, then those it
does not (a segment closed during a kill, the one being written); an MCAP file up to where it
is torn, the readable part of a torn last chunk included; an SQLite3 file's committed
messages (of a file cut short, those on the pages left). They are written into one new bag,
BAG_recovered beside BAG or -o DIR outside BAG (MCAP, or SQLite3 if the bag was), with a
proper metadata.yaml; an existing output is refused unless --force is given and it is a bag
(replaced once the new bag is complete). The report gives the messages recovered per topic,
the segments and bytes that could not be read and, against metadata.yaml's message counts,
how many messages were lost.

A healthy bag (every file whole and holding what metadata.yaml lists) is reported as
"complete and readable"; nothing is written, exit status 0. A bag of which nothing can be
read (random bytes, an SQLite3 file of a killed recorder, which commits only when closed)
gives one line saying why, for each file, and exit status 1.
"""


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_bag', description='Inspect, export and plot a rosbag2 bag (MCAP or SQLite3).')
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('info', help='topics, types and message counts')
    p.add_argument('bag', type=Path, help='bag directory')
    p.set_defaults(func=cmd_info)
    p = sub.add_parser(
        'recover', help='write what can be read of a broken bag into a new bag beside it',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=RECOVER_HELP)
    p.add_argument('bag', type=Path,
                   help='one bag directory (metadata.yaml and/or .mcap/.db3 files in it)')
    p.add_argument('-o', '--output', type=Path, metavar='DIR',
                   help='directory of the recovered bag (default: BAG_recovered beside BAG)')
    p.add_argument('--force', action='store_true',
                   help='replace the output if it exists and is a bag (only metadata.yaml and '
                        '.mcap/.db3 files in it); anything else is never replaced')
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
