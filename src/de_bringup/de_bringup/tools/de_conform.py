"""
``de_conform``: check a running bench (ours or a user's driver) against docs/DRIVER.md.

It finds the bench's topics in ``--namespace``, drives it through a fixed script of commands
(a baseline, a step, a command beyond the rating, a second commander, a silence, optionally a
stop command: :mod:`de_bringup.conformance.probe`) and prints one row per driver obligation:
pass, FAIL or n/a, the measured value and the limit
(:mod:`de_bringup.conformance.obligations`). Exit 0 when no row failed, 1 when one did or the
bench could not be checked (no bench in the namespace: one line naming the missing topics),
2 for a bad command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
import sys

import rclpy

from de_bringup.conformance import obligations as ob
from de_bringup.conformance import observation as seen
from de_bringup.conformance.probe import ConformanceError
from de_bringup.conformance.probe import Session
from de_bringup.conformance.probe import Settings
from de_bringup.tools.cli import check_writable
from de_bringup.tools.cli import command_parser
from de_bringup.tools.cli import number
from de_bringup.tools.cli import parse_args
from de_bringup.tools.cli import progress
from de_bringup.tools.cli import write_json

PROG = 'de_conform'


def _probe(text: str) -> seen.ProbeSine:
    """``HZ:VOLTS`` as a probe sine (argparse type)."""
    hz, sep, volts = text.partition(':')
    try:
        probe = seen.ProbeSine(float(hz), float(volts))
    except ValueError:
        probe = None
    if not sep or probe is None or not (math.isfinite(probe.frequency) and probe.frequency > 0
                                        and math.isfinite(probe.amplitude)
                                        and probe.amplitude > 0):
        raise argparse.ArgumentTypeError(f'{text!r}: give HZ:VOLTS, both > 0 (e.g. 32:100)')
    return probe


def _positive(text: str) -> float:
    value = number(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f'{text!r}: give a number > 0')
    return value


def build_arg_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        PROG, 'Check a running bench (the simulated bench or a real amplifier driver, in a '
              'namespace) against the driver obligations of docs/DRIVER.md, over its topics. '
              'Prints one row per obligation (pass / FAIL / n/a, measured, limit); exit 1 on '
              'any FAIL, 0 otherwise, 2 on a bad command line.',
        'de_conform --namespace /act1 --rated-voltage 2100 --probe 32:100')
    parser.add_argument('--namespace', default='', help='namespace of the bench, e.g. /act1')
    parser.add_argument('--rated-voltage', type=_positive, metavar='V',
                        help="the bench's rated voltage, V (default: the rated_voltage "
                             'parameter of a node named bench; without either the clip row '
                             'is n/a and the levels are fractions of 1000 V)')
    parser.add_argument('--rated-energy', type=_positive, metavar='J',
                        help='rated field energy, J (default: the bench node\'s rated_energy)')
    parser.add_argument('--probe', type=_probe, metavar='HZ:VOLTS',
                        help='the probing sine expected in voltage (default: the bench node\'s '
                             'probe_frequency / probe_amplitude when its transducer is tube)')
    parser.add_argument('--watchdog-limit', type=_positive, metavar='S',
                        help='s from the last command to the safe level (default: from the '
                             "bench node's timeouts, else 0.1 s real time, 4 s lockstep)")
    parser.add_argument('--stop-command', metavar='"SHELL CMD"',
                        help='a shell command that stops the bench (e.g. "kill -INT 1234"); '
                             'its last blocks must be at the safe level (default: no '
                             'shutdown row)')
    parser.add_argument('--duration-per-phase', type=_positive, default=1.0, metavar='S',
                        help='s of samples per phase of the script (default 1)')
    parser.add_argument('--wait', type=_positive, default=10.0, metavar='S',
                        help="s to wait for the bench's topics (default 10)")
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='also write the rows to FILE as JSON')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_arg_parser()
    args = parse_args(parser, argv)
    try:
        check_writable(args.json)
    except OSError as err:
        parser.error(f'--json: {err}')
    namespace = ('/' + args.namespace.lstrip('/')) if args.namespace else ''
    settings = Settings(namespace=namespace, rated_voltage=args.rated_voltage,
                        rated_energy=args.rated_energy, probe=args.probe,
                        watchdog_limit=args.watchdog_limit, stop_command=args.stop_command,
                        duration_per_phase=args.duration_per_phase, wait=args.wait)
    rclpy.init()
    session = Session(settings, progress(args.quiet))
    try:
        rows = session.run()
    except ConformanceError as err:
        print(f'{PROG}: error: {err}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    finally:
        session.close()
        rclpy.try_shutdown()
    print(ob.table(rows), flush=True)
    failed = [r.obligation for r in rows if r.status == ob.FAIL]
    print(f'{PROG}: ' + (f'FAIL: {", ".join(failed)}' if failed else
                         'every applicable obligation met'), flush=True)
    if args.json is not None:
        write_json(args.json, {'namespace': namespace or '/',
                               'rows': [dataclasses.asdict(r) for r in rows]})
    return ob.exit_status(rows)


if __name__ == '__main__':
    sys.exit(main())
