"""
``de_bag``: a bag of this project: ``info``, ``csv``, ``plot`` (PNG, one axis per unit),
``recover`` (a new bag of what a broken or killed one holds) and ``play``.

Reads MCAP and SQLite3 bags, segmented ones as one bag. A missing, empty or broken bag, an
unknown topic or field, or an output that exists gives one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import csv
import logging
from pathlib import Path
import sys
import time

import numpy as np

from de_bringup.analysis.plotting import grid
from de_bringup.analysis.plotting import pyplot
from de_bringup.analysis.plotting import save
from de_bringup.analysis.plotting import si_prefix
from de_bringup.analysis.series import bag_info
from de_bringup.analysis.series import parse_series_specs
from de_bringup.analysis.series import plot_data
from de_bringup.analysis.series import PlotData
from de_bringup.analysis.series import read_series
from de_rosbag.opening import bag_segments
from de_rosbag.typestore import BagError
from de_rosbag.recover import recover_bag
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import namespace_problem


def _fresh(path: Path, force: bool, source: Path | None = None) -> Path:
    """
    An output file to write: refused if it exists (without ``force``), is a directory, or
    lies in the bag ``source`` it is made from (no tool writes over or into its input: a csv
    ``-o`` onto the bag's .mcap with --force would destroy the recording).
    """
    if source is not None:
        bag, out = Path(source).resolve(), path.resolve()
        if out == bag or bag in out.parents:
            raise BagError(f'{path} lies in the bag {source} it is made from: write it '
                           'elsewhere (no output goes over or into its input)')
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


def _when(ns: int | None) -> str:
    """A bag time as ``ros2 bag info`` gives it: the date (for wall-clock times) and seconds."""
    if ns is None:
        return '-'
    seconds = f'{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}'
    if ns < 1_000_000_000 * 1_000_000_000:  # before 2001: sim time, no date to give
        return f'{seconds} s'
    day = time.strftime('%b %e %Y %H:%M:%S', time.localtime(ns // 1_000_000_000))
    return f'{day}.{ns % 1_000_000_000 // 1_000_000:03d} ({seconds})'


def _bytes(n: int) -> str:
    if n < 1024:
        return f'{n} B'
    power = min(3, int(np.log2(n) // 10))
    return f'{n / 1024 ** power:.1f} {("KiB", "MiB", "GiB")[power - 1]}'


def cmd_info(args: argparse.Namespace) -> int:
    info = bag_info(args.bag)
    print(f'Files:             {", ".join(info.files)}')
    print(f'Bag size:          {_bytes(info.size)}')
    print(f'Storage id:        {info.storage}')
    print(f'Duration:          {info.duration_ns * 1e-9:.9f} s')
    print(f'Start:             {_when(info.start_ns)}')
    print(f'End:               {_when(info.end_ns)}')
    print(f'Messages:          {info.messages}')
    print('Topic information:')
    width = max([len(t.topic) for t in info.topics] + [5])
    print(f'{"topic":<{width}}  {"messages":>9}  {"rate (Hz)":>9}  type')
    for t in info.topics:
        rate = '-' if t.rate is None else f'{t.rate:.0f}' if t.rate >= 1e3 else f'{t.rate:.4g}'
        print(f'{t.topic:<{width}}  {t.count:>9}  {rate:>9}  {t.msgtype}')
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
    series = read_series(args.bag, args.topic, args.fields, setpoints_in_force=True)
    if not len(series['t']):  # no empty output, no exit 0
        raise BagError(f'{args.bag}: {args.topic} holds no messages: nothing to export')
    columns = ['t', *args.fields]
    rows = zip(*(series[c] for c in columns))
    if args.output is None:
        _write_csv(sys.stdout, columns, rows)
    else:
        path = _fresh(args.output, args.force, args.bag)
        try:
            with open(path, 'w', newline='') as out:
                _write_csv(out, columns, rows)
        except OSError as err:
            raise _cannot_write(path, err) from None
    if args.output is not None:
        print(f'{args.output}: {len(series["t"])} rows')
    return 0


def draw_plot(data: PlotData, title: str):
    """
    A figure of ``data``: one axis per unit (a series without a known unit gets its own), on a
    shared time axis, each axis in the SI prefix its data need (mm, kV, \u00b5A; ms for a short
    run), legends ``topic:field [unit]``; a setpoint drawn as a step to the bag's end.
    """
    plt = pyplot()
    groups: dict[object, list] = {}
    for k, s in enumerate(data.series):
        groups.setdefault(s.unit if s.unit is not None else ('no unit', k), []).append(s)
    fig, axes = plt.subplots(len(groups), 1, sharex=True, squeeze=False,
                             figsize=(8, 2.2 * len(groups) + 0.8))
    time_unit, time_factor = si_prefix('s', [[data.end], *(s.t for s in data.series)],
                                       largest=0)
    for ax, (unit, members) in zip(axes[:, 0], groups.items()):
        shown, factor = si_prefix(unit if isinstance(unit, str) else None,
                                  [s.y for s in members])
        for s in members:
            t, y = s.t, s.y
            style = {}
            if len(t) <= 50:  # few points: each message shown
                style.update(marker='.', markevery=list(range(len(t))))
            if s.msgtype.endswith('/Setpoint') and len(t):  # a setpoint holds until the next
                t, y = np.append(t, max(data.end, t[-1])), np.append(y, y[-1])
                style['drawstyle'] = 'steps-post'
            label = f'{s.topic}:{s.field}' + (f' [{shown}]' if s.unit else '')
            ax.plot(t * time_factor, y * factor, lw=0.8, label=label, **style)
        fields = {s.topic.rsplit('/', 1)[-1] if s.field == 'data' else s.field for s in members}
        name = fields.pop() if len(fields) == 1 else ''
        ax.set_ylabel(f'{name} [{shown}]'.strip() if isinstance(unit, str) else name)
        grid(ax)
        ax.legend(loc='best', fontsize='small')
    axes[-1, 0].set_xlabel(f'time since the bag start ({time_unit})' if data.bag_time
                           else f'time since the first plotted message ({time_unit})')
    axes[0, 0].set_title(title, fontsize='medium')
    return fig


def axis_units(fig) -> list[str]:
    """The unit of each axis of a :func:`draw_plot` figure, as its label gives it ('-': none)."""
    return [ax.get_ylabel().rpartition('[')[2].rstrip(']') if ax.get_ylabel().endswith(']')
            else '-' for ax in fig.axes]


def cmd_plot(args: argparse.Namespace) -> int:
    problem = namespace_problem(args.namespace.rstrip('/'))  # /act1/ is /act1, as de_bag play
    if problem:
        raise BagError(f'--namespace: {problem}')
    data = plot_data(args.bag, parse_series_specs(args.series), args.namespace)
    if not any(len(s.t) for s in data.series):  # no empty figure, no exit 0
        raise BagError(f'{args.bag}: no message on ' + ', '.join(
            dict.fromkeys(s.topic for s in data.series)) + ': nothing to plot')
    if not data.bag_time:
        print(f'de_bag: note: {args.bag}: the stamps are not in the time base of the bag\'s '
              'receive times: time is counted from the first plotted message', file=sys.stderr)
    out = _fresh(args.output, args.force, args.bag)
    title = Path(args.bag).resolve().name
    if args.namespace.strip('/'):
        title += f', rig /{args.namespace.strip("/")}'
    fig = draw_plot(data, title)
    units = ', '.join(axis_units(fig))
    try:
        save(fig, out, dpi=120)
    except OSError as err:
        raise _cannot_write(out, err) from None
    except ValueError as err:  # a suffix matplotlib has no writer for
        raise BagError(f'{out}: {err}') from None
    print(f'{out}: {len(data.series)} series on {len(fig.axes)} axes ({units}), '
          f'{sum(len(s.t) for s in data.series)} points')
    return 0


PLOT_HELP = """\
Plot series of a bag against time, to PNG (or any format matplotlib writes: .svg, .pdf).

Each SERIES is TOPIC:FIELD (truth:displacement strain:displacement voltage:data), or give one
TOPIC and its FIELDs (truth displacement capacitance). Fields are dotted for nested ones
(header.stamp); the data of a SampleBlock (voltage, current) gives one point per sample, at
its own sample time. Series of the same unit share an axis, each other unit has its own
axis below; the units come from the comments of the de_interfaces .msg files (load: N), each
axis in the SI prefix that puts its largest value in [0.3, 300) (displacement in mm, voltage
in kV, current in uA; time in ms for a bag shorter than 0.3 s, never in ks). Time runs from
the bag's start (its first message). A setpoint is drawn as a step from the time it came
into force: its stamp, or its arrival (receive time) when it was stamped earlier (a stamp 0,
"from the next estimate on", of an older de_setpoint). With --namespace NS a relative TOPIC
is the rig's in NS (truth is NS/truth, as ROS resolves it); /clock and other absolute topics
stay as given.
"""


def cmd_play(args: argparse.Namespace) -> int:
    from de_rosbag.play import play
    from de_rosbag.play import PlayOptions

    return play(PlayOptions(
        bag=args.bag, topics=tuple(args.topics) if args.topics else None, rate=args.rate,
        clock=args.clock, lockstep=args.lockstep, timeout=args.timeout,
        namespace=args.namespace, wait=args.wait))


PLAY_HELP = """\
Replay the topics of a bag into a live graph, e.g. a recorded run's voltage and current into
a fresh fft_estimator, or its setpoints into a controller.

Each topic is published with the QoS its recorded publishers offered (metadata.yaml
offered_qos_profiles, as ros2 bag play does): setpoint reliable and transient-local, so
controllers match it; where the bag does not know the history (discovery gives none) the
player keeps the last 1000 messages. Messages go out at their recorded times, --rate times
as fast, or, with --lockstep TOPIC, each block after TOPIC has answered the last one (as the
lockstep bench waits for its command). It first waits up to --wait s for a subscriber on
every topic, and at the end until every message is acknowledged. Exit status 0 when played,
1 on a bad bag or argument (one line), 130 when stopped by Ctrl-C.
"""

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
read (random bytes, an SQLite3 file killed before its first commit: the recorder commits
every 256 KiB or 1 s) gives one line saying why, for each
file, and exit status 1.
"""


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_bag', description='Inspect, export and plot a rosbag2 bag (MCAP or SQLite3).')
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('info', help='files, start, end, duration; per topic: type, '
                                    'message count and rate')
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
    p = sub.add_parser(
        'play', help='replay topics of a bag with their recorded QoS and timing',
        formatter_class=argparse.RawDescriptionHelpFormatter, description=PLAY_HELP)
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('--topics', nargs='+', metavar='TOPIC',
                   help='topics to replay, as recorded (voltage is /voltage; default: every '
                        'topic with messages)')
    p.add_argument('--rate', type=float, default=1.0,
                   help='speed factor of the recorded timing (default 1; 2: twice as fast)')
    p.add_argument('--clock', action='store_true',
                   help='publish /clock with the bag time of each message, for sim-time nodes '
                        '(a recorded /clock is then not replayed)')
    p.add_argument('--lockstep', metavar='TOPIC',
                   help='pace by answers instead of time: the next block only after TOPIC '
                        '(capacitance, strain or command) answered the last one')
    p.add_argument('--timeout', type=float, default=1.0,
                   help='s to wait for a lockstep answer before going on (default 1)')
    p.add_argument('--namespace', default='', metavar='NS',
                   help='replay /voltage as NS/voltage, /clock as NS/clock (default: as recorded)')
    p.add_argument('--wait', type=float, default=5.0,
                   help='s to wait for a subscriber on every topic before starting (default 5)')
    p.set_defaults(func=cmd_play)
    p = sub.add_parser(
        'csv', help='export fields of one topic to CSV',
        description='Export fields of one topic to CSV, one row per message (per sample of a '
                    "SampleBlock's data), column t first: the message's header.stamp, s (for "
                    'a setpoint the time it came into force: its stamp, or its arrival when '
                    'stamped earlier).')
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('topic', help='topic, e.g. truth or /act1/current')
    p.add_argument('fields', nargs='+',
                   help='fields (dotted for nested, header.stamp in s); data of a SampleBlock '
                        'per sample')
    p.add_argument('-o', '--output', type=Path, help='output file (default: stdout)')
    p.add_argument('--force', action='store_true', help='overwrite an existing output')
    p.set_defaults(func=cmd_csv)
    p = sub.add_parser('plot', help='plot TOPIC:FIELD series against time, to PNG',
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description=PLOT_HELP)
    p.add_argument('bag', type=Path, help='bag directory')
    p.add_argument('series', nargs='+', metavar='SERIES',
                   help='TOPIC:FIELD ..., or TOPIC FIELD ...')
    p.add_argument('-o', '--output', type=Path, required=True, help='output file (.png)')
    p.add_argument('--force', action='store_true', help='overwrite an existing output')
    p.add_argument('--namespace', default='', metavar='NS',
                   help="the rig's namespace: truth is NS/truth (default: none, /truth)")
    p.set_defaults(func=cmd_plot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    logging.basicConfig(format='de_bag: %(message)s', level=logging.WARNING)
    try:
        return args.func(args)
    except BagError as err:
        return fail('de_bag', err)
    except BrokenPipeError:
        return 0


if __name__ == '__main__':
    sys.exit(main())
