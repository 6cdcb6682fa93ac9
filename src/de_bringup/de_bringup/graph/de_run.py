"""
The ``de_run`` command line: nodes, parameters, bag and pacing into a run (or rigs in processes), its exit status.

Exit status: 0 done; 1 the run failed or was refused (one line); 3 a real-time loop fell back
to the safe command or lost blocks (unless ``--tolerate-fallbacks``); 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path
import sys

from de_bringup.graph.health import EXIT_FALLBACK
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.parameters import node_fqn
from de_bringup.graph.parameters import params_file_sections
from de_bringup.graph.parameters import parse_value
from de_bringup.graph.parameters import section_matches
from de_bringup.graph.progress import factor_text
from de_bringup.graph.rig_processes import DOMAIN_CHECK
from de_bringup.graph.rig_processes import rig_domains
from de_bringup.graph.rig_processes import run_rig_processes
from de_bringup.graph.runner import run
from de_bringup.graph.spec import NODE_REGISTRY
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec
from de_bringup.tools.cli import command_parser
from de_bringup.tools.cli import number
from de_node_common.scheduling import POLICIES


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        'de_run', 'Compose nodes in one process (or one process each), run them in lockstep '
                  '(or in real time) to a sim-time end and record a rosbag2 bag into bags/.',
        'de_run bench constant_command -p bench:block_size=32 -p constant_command:voltage=100.0 '
        '--duration 2 --bag bags/try1.  Exit status: 0 done; 1 the run failed or was refused '
        f'(one line); {EXIT_FALLBACK} a real-time run whose loop fell back to the safe command '
        'or lost blocks (real-time health line; --tolerate-fallbacks: 0); 130 Ctrl-C')
    parser.add_argument('nodes', nargs='+', metavar='NODE',
                        help=f'nodes to run: {", ".join(sorted(NODE_REGISTRY))}')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NODE:NAME=VALUE',
                        help='a parameter of one node (value read as YAML)')
    parser.add_argument('--params-file', action='append', default=[], metavar='NODE:FILE',
                        help='parameters for one node: a YAML file of name: value, or a ROS 2 '
                             'parameter file (its sections that apply to NODE, matched as ROS '
                             '2 does: full name, /* and /**)')
    parser.add_argument('--duration', type=float, required=True,
                        help='sim time to run, s (in real time: wall time)')
    parser.add_argument('--realtime', action='store_true',
                        help='the bench paces itself to the wall clock (bench lockstep false, '
                             'as -p bench:lockstep=false); the bag is stamped in system time')
    parser.add_argument('--external-bench', action='store_true',
                        help='compose no bench: run against a bench already running in '
                             '--namespace (our bench started by hand, another host, a '
                             "driver); wait for its topics, release it if it is held "
                             '(hold_start), count --duration from where it is (implied when '
                             'no bench node is given and --namespace is)')
    parser.add_argument('--bench-timeout', type=float, default=10.0, metavar='S',
                        help='with an external bench: wall s to wait for its voltage, '
                             'current, truth (and, in lockstep, /clock) publishers (default '
                             '10)')
    parser.add_argument('--scheduling', choices=POLICIES, default='fifo',
                        help='in real time: the scheduling of the run\'s process, its threads '
                             'and children: fifo (SCHED_FIFO priority 10 where permitted, else '
                             'niceness -10), nice, none (default fifo; said in the log)')
    parser.add_argument('--tolerate-fallbacks', action='store_true',
                        help=f'in real time: exit 0 even when the loop fell back to the safe '
                             f'command (watchdog trips, blocks at the safe command) or lost '
                             f'blocks (else exit {EXIT_FALLBACK})')
    parser.add_argument('--bag', type=Path, help='bag directory to write (default: none)')
    parser.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    parser.add_argument('--segment-duration', type=float, default=0.0, metavar='S',
                        help='write the bag in segments of S s of sim time: a SIGKILL of the '
                             'recorder loses at most the last one (default 0: one file)')
    parser.add_argument('--topics', nargs='+', help='topics to record (default: the contract)')
    parser.add_argument('--namespace', default='', help='namespace of every node, e.g. /act1')
    parser.add_argument('--separate-processes', action='store_true',
                        help='one process per node instead of one for all')
    parser.add_argument('--rigs', type=rig_count, default=0, metavar='N',
                        help='run N copies of the rig, in namespaces <namespace>/rig1 .. rigN '
                             '(default: one rig in --namespace); in one process and one graph, '
                             'not recorded, unless --rig-processes')
    parser.add_argument('--rig-processes', action='store_true',
                        help='with --rigs: each rig a de_run process of its own on DDS domain '
                             'ROS_DOMAIN_ID + k - 1 for rig k (each checked free, 0 .. 232), '
                             'recording BAG/rigK; one combined progress line; exit 1 if a rig '
                             'failed (the others run to their end, bags complete)')
    parser.add_argument('--domain-check', type=domain_check_seconds, default=None, metavar='S',
                        help='with --rig-processes: wall s to listen for nodes on each rig\'s '
                             'domain before any rig starts (0 < S <= 60, default '
                             f'{DOMAIN_CHECK:g}); longer on a busy host or across hosts')
    return parser


def domain_check_seconds(text: str) -> float:
    """``--domain-check``: wall s in (0, 60] (argparse's ``type``)."""
    seconds = number(text)
    if not 0.0 < seconds <= 60.0:
        msg = f'expected wall seconds in (0, 60], got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return seconds


def rig_count(text: str) -> int:
    """``--rigs``: a whole number of rigs >= 1 (argparse's ``type``)."""
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        msg = f'expected a whole number of rigs >= 1, got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return count


def numbered_rigs(count: int, namespace: str = '') -> tuple[str, ...]:
    """The namespaces of ``count`` rigs: ``<namespace>/rig1`` .. (absolute)."""
    base = namespace.strip('/')
    return tuple(f'/{base}/rig{k}' if base else f'/rig{k}' for k in range(1, count + 1))


def spec_from_args(args: argparse.Namespace) -> RunSpec:
    """The run of the command line: one rig in ``--namespace``, or ``--rigs`` in one graph."""
    if not args.rigs:
        return _rig_spec(args, args.namespace, args.bag)
    if args.bag is not None:
        msg = ('--bag with --rigs needs --rig-processes (a bag per rig process); several rigs '
               'in one process cannot be recorded yet')
        raise RunError(msg)
    specs = rig_specs(args)
    if any(spec.nodes != specs[0].nodes for spec in specs):
        msg = ('the rigs got different parameters (a --params-file section for some rigs): '
               'rigs in one process share theirs; add --rig-processes')
        raise RunError(msg)
    return dataclasses.replace(specs[0], namespace='',
                               rigs=tuple(spec.namespace for spec in specs))


def rig_specs(args: argparse.Namespace) -> tuple[RunSpec, ...]:
    """One run per rig of ``--rigs``: in its namespace, recording ``BAG/rigK``."""
    return tuple(_rig_spec(args, rig, args.bag / rig.rsplit('/', 1)[-1] if args.bag else None)
                 for rig in numbered_rigs(args.rigs, args.namespace))


def _rig_spec(args: argparse.Namespace, namespace: str, bag: Path | None) -> RunSpec:
    """The run of one rig in ``namespace``, its parameter files matched to its node names."""
    params: dict[str, dict] = {name: {} for name in args.nodes}
    for item in args.params_file:
        node, _, path = item.partition(':')
        if node not in params or not path:
            raise RunError(f'--params-file {item!r}: expected NODE:FILE with NODE one of the run')
        sections = params_file_sections(Path(path))
        fqn = node_fqn(node, namespace)
        if sections and not any(section_matches(key, fqn) for key in sections):
            msg = (f'--params-file {item}: no section of it is for {fqn} (it has '
                   f'{", ".join(sections)}; ROS 2 matches the full node name, /* and /**)')
            raise RunError(msg)
        params[node].update(load_params_file(Path(path), node, namespace))
    for item in args.param:
        target, _, value = item.partition('=')
        node, _, name = target.partition(':')
        if node not in params or not name or not value:
            raise RunError(f'-p {item!r}: expected NODE:NAME=VALUE with NODE one of the run')
        try:
            params[node][name] = parse_value(value)
        except RunError as err:
            raise RunError(f'-p {item!r}: {err}') from None
    nodes = tuple(NodeSpec(name, params[name]) for name in args.nodes)
    external = args.external_bench or (
        bool(namespace) and not any(n.executable == 'bench' for n in nodes))
    return RunSpec(nodes=nodes, duration=args.duration, bag=bag, storage=args.storage,
                   segment_duration=args.segment_duration,
                   topics=tuple(args.topics) if args.topics else None,
                   namespace=namespace, separate_processes=args.separate_processes,
                   realtime=args.realtime, external_bench=external,
                   bench_timeout=args.bench_timeout, scheduling=args.scheduling)


def main(argv: list[str] | None = None) -> int:
    # Progress lines ('bench released', a rig's pid, the end) reach a log file or a pipe as
    # they happen, not at exit: Python block-buffers stdout that is not a terminal.
    sys.stdout.reconfigure(line_buffering=True)
    parser = build_arg_parser()
    args = parser.parse_args(argv)
    if args.rig_processes and not args.rigs:
        parser.error('--rig-processes needs --rigs N')
    if args.domain_check is not None and not args.rig_processes:
        parser.error('--domain-check needs --rig-processes')
    if args.rigs and (args.external_bench or 'bench' not in args.nodes):
        parser.error('--rigs composes a bench per rig: give the bench node, without '
                     '--external-bench')
    try:
        if args.rig_processes:
            specs = rig_specs(args)
            domains = rig_domains(os.environ.get('ROS_DOMAIN_ID', ''), args.rigs)
            return run_rig_processes(specs, domains, domain_check=args.domain_check or
                                     DOMAIN_CHECK, tolerate_fallbacks=args.tolerate_fallbacks)
        spec = spec_from_args(args)
        result = run(spec)
    except RunError as err:
        print(f'de_run: error: {err}', file=sys.stderr)
        return 1
    print(f'de_run: {result.sim_time:g} s sim in {result.wall_time:.2f} s wall '
          f'(real-time factor {factor_text(result.real_time_factor)})'
          + (f'; bag {result.bag}: {sum(result.counts.values())} messages' if result.bag else ''))
    if result.interrupted:
        return 130
    if result.health is not None and result.health.fell_back and not args.tolerate_fallbacks:
        print(f'de_run: the real-time loop fell back: {", ".join(result.health.reasons())} '
              f'(exit {EXIT_FALLBACK}; --tolerate-fallbacks accepts it)', file=sys.stderr)
        return EXIT_FALLBACK
    return 0


if __name__ == '__main__':
    sys.exit(main())

