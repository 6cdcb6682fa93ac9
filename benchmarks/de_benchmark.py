"""
``de_benchmark``: how fast the graph and its cores run, each number beside a same-run baseline.

Machines are noisy (and shared), so every number is reported with a baseline measured in the
same run of this tool, and as their ratio; the targets are those of issue 14 (the FFT
estimator's, the real-time harness's, the recorder's and the soak's from issue 5).
Measurements (``--only`` takes these names):

``tube_rtf``
    Real-time factor (sim s / wall s) of the tube closed loop of the tube Eq. 12 scenario (bench
    tube/hva, ``fft_estimator`` with the calibrated cubic model, ``pi_controller`` on the
    estimate, ``setpoint_waveform`` multi-sine, and the recorder writing MCAP: what a scenario
    runs) in lockstep, in one process and in one process per node. Baseline: the smoke loop
    (bench rc/ideal + ``constant_command``, recorded) at the same block rate, in the same
    mode; target ratio >= 0.5. Smoke loop and loop run alternately three times (once with
    ``--quick``): the row is the run of each with the median real-time factor, the note lists
    the three pair ratios (``stack_rtf`` alike). Then the deliveries per block of the loop and
    of the smoke loop (publishes x subscriptions matched at each publish, the recorder and the
    runner's monitor included; counted in a short run of each in one process) and, per mode,
    the measured ratio beside the ratio deliveries alone would give (smoke deliveries / loop
    deliveries per block), with the cost of one delivery (the smoke loop's wall time per block
    over its deliveries per block). And the CPU spent inside each node's subscription callbacks
    per block (``tube_callback_cpu_per_block``, short runs of their own, loop against smoke
    loop, the per-node split in the note), so that the gap splits into our callbacks and the
    middleware's deliveries. The calibration is fitted once at the start (the
    ``tube_calibration`` scenario) unless ``--calibration FILE`` gives one.
``stack_rtf``
    Real-time factor of the stack closed loop (bench stack/flyback at 20 kHz, free stack,
    ``ekf_estimator``, ``smc_controller`` 3PC adaptive, ``setpoint_waveform`` with the
    Fig. 8 energy steps; no recording), 1 ms (20-sample) blocks (target ratio >= 0.6 and
    >= 2x real time) and 1-sample blocks (target ratio >= 0.6). Baseline: the smoke loop at
    the same 20 kHz and block size. Deliveries per block as for ``tube_rtf``.
``cores``
    Throughput outside ROS, samples per wall second, best of three repetitions, as a ratio
    over the input rate it has to keep up with (the baseline): the windowed FFT estimator
    (node settings; 1024 Hz; target >= 1000), the EKF, compiled (numba), unrolled and
    filterpy, in 20- and 1-sample blocks (20 kHz; target >= 50 for the fastest available,
    compiled or else unrolled, in 20-sample blocks; the 1-sample rows show the per-call cost
    around the kernel), and the tube and stack bench models (1024 Hz, 32-sample
    blocks; 20 kHz, 20- and 1-sample blocks, target >= 20). The input streams are simulated
    first by the bench models themselves.
``startup``
    Wall time from the start of a ``de_run`` process of a short rig to the first command the
    bench receives (the wall-clock stamp of the bench's own log line for it): the stack rig
    (``ekf_estimator``) with numba's on-disk cache empty (a fresh ``NUMBA_CACHE_DIR``) and
    again with it warm, and the tube rig (``fft_estimator``); target <= 2 s. Baseline: the
    smoke loop's.
``rig_processes``
    4 tube rigs (not recorded) as ``de_run --rigs 4 --rig-processes`` (each rig a process in a
    DDS domain of its own) against ``--rigs 1 --rig-processes``: aggregate sim s per wall s;
    target ratio >= 1.6. Beside it: the cores one tube rig and one stack rig process use (CPU s
    over wall s from the bench's release to its last line, ``rig_process_cores_*``), four
    busy-loop processes against one (``cpu_processes_4``: what any four processes get on this
    machine now), and the measured aggregate against the bound min(4, cores / cores of one rig)
    (``rig_processes_4_bound``).
``jobs``
    ``de_reproduce --only`` a mix of short and long tube and stack scenarios with their two
    calibrations (``--out`` a temporary directory; the share of the full reproduction's wall
    time they stand for is in the row's note) with ``--jobs 2`` (two long-lived worker
    processes) against ``--jobs 1``, wall time; target ratio <= 0.6.
``realtime``
    The tube loop with the bench in real time (``lockstep: false``, waveform on the system
    clock), in one process, for 60 s (``--quick``: 5 s): latency from the bench's publish of a
    block to the arrival at the bench of the command that answers it (median and p99), and
    missed deadlines (blocks whose command arrived after the next block started, or never).
    The bench's optional ``BlockTiming`` diagnostic (``de_hw_sim.lockstep``) records the times.
    Baseline: the smoke loop in real time, same length.
``recorder``
    The tube loop in one process at full lockstep rate with the recorder: every ``publish`` of
    the run is counted at the publisher (a counting wrapper around rclpy's
    ``Publisher.publish``, installed for this run only) and compared with what the recorder
    wrote, per recorded topic (target: none lost). Its CPU share: the process CPU time
    (``time.process_time``, all threads) per sim second of the same run without the recorder
    against with it, ``1 - without / with``; and, from a shorter run under cProfile, the
    recorder's callbacks' cumulative time over the whole run's.
``scale``
    The tube loop (without recording) with 1, 2, 4 and 8 rigs in namespaces ``/act1`` ..
    in one process and one graph (``RunSpec.rigs``; each rig's ``/clock`` remapped to
    ``<rig>/clock``, see the runner's docstring for why): the slowest rig's real-time
    factor against one rig's, and the aggregate (N x real-time factor).
``soak``
    The tube loop for an hour of sim time (``--quick``: 300 s), recorded: resident memory at
    the end against at 20 % of the run (target <= 1.10) and the real-time factor of the last
    fifth against the first (target >= 0.8).

The measurements are the modules of :mod:`de_bringup.benchmark` (``graph_rtf`` with
``deliveries``, ``cores``, ``startup``, ``scaling``, ``jobs``, ``realtime``, ``recorder``,
``soak``; the table: ``report``); this is their CLI.

Every run gets its own temporary bag directory (removed at the end) and the DDS domain of the
environment (set ``ROS_DOMAIN_ID`` to keep others' runs out; ``rig_processes`` uses it and the
next three, ``jobs`` the next domains, as ``de_reproduce --jobs`` does). ``--profile DIR``
writes a cProfile file per in-process run and prints its ten hottest functions.

Exit status: 0 when the measurements ran (whether or not targets are met: the table says),
1 when a run failed, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
from pathlib import Path
import sys
import time
from typing import Callable

from benchmarks.cores import measure_cores
from benchmarks.graph_rtf import measure_stack_rtf
from benchmarks.graph_rtf import measure_tube_rtf
from benchmarks.jobs import measure_jobs
from benchmarks.realtime import measure_realtime
from benchmarks.recorder import measure_recorder
from benchmarks.report import format_table
from benchmarks.report import machine
from benchmarks.report import Row
from benchmarks.scaling import measure_rig_processes
from benchmarks.scaling import measure_scale
from benchmarks.session import BenchmarkSession
from benchmarks.soak import measure_soak
from benchmarks.startup import measure_startup
from de_bringup.graph.spec import RunError
from de_bringup.tools.cli import check_writable
from de_bringup.tools.cli import command_line
from de_bringup.tools.cli import fail
from de_bringup.tools.cli import write_json

MEASUREMENTS: dict[str, Callable[[BenchmarkSession], list[Row]]] = {
    'tube_rtf': measure_tube_rtf,
    'stack_rtf': measure_stack_rtf,
    'cores': measure_cores,
    'startup': measure_startup,
    'rig_processes': measure_rig_processes,
    'jobs': measure_jobs,
    'realtime': measure_realtime,
    'recorder': measure_recorder,
    'scale': measure_scale,
    'soak': measure_soak,
}


def build_arg_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='de_benchmark',
        description='Measure real-time factors, core throughput, real-time latency, the '
                    'recorder, start-up and multi-rig and multi-job scaling, each beside a '
                    'baseline measured in the same run, and print the table (targets of '
                    'issue 14).',
        epilog=f'measurements: {", ".join(MEASUREMENTS)}. Set ROS_DOMAIN_ID so that other '
               'runs on the host do not cross-talk.')
    parser.add_argument('--quick', action='store_true',
                        help='short runs (seconds of sim time): checks that it works, the '
                             'numbers are rougher')
    parser.add_argument('--only', nargs='+', choices=list(MEASUREMENTS), metavar='NAME',
                        help='run only these measurements (default: all)')
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='also write the rows, the machine and the command as JSON')
    parser.add_argument('--calibration', type=Path, metavar='FILE',
                        help='sensing-model parameter file (de_calibrate / tube_calibration); '
                             'default: run tube_calibration once when a tube loop needs it')
    parser.add_argument('--verbose', action='store_true',
                        help="show the nodes' INFO log lines (default: warnings and errors)")
    parser.add_argument('--profile', type=Path, metavar='DIR',
                        help='run each in-process graph under cProfile and write DIR/NAME.prof')
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_arg_parser().parse_args(argv)
    from rclpy.logging import get_logger_level
    from rclpy.logging import LoggingSeverity
    from rclpy.logging import set_logger_level
    level = get_logger_level('')
    if not args.verbose:
        # The nodes' INFO lines (in-process runs) would bury the progress lines.
        set_logger_level('', LoggingSeverity.WARN)
    try:
        return _main(args, argv)
    finally:
        set_logger_level('', level)  # a caller in this process (a test) keeps its logging


def _main(args: argparse.Namespace, argv: list[str] | None) -> int:
    names = args.only or list(MEASUREMENTS)
    try:
        check_writable(args.json)  # before minutes of measuring, not after
    except OSError as err:
        return fail('de_benchmark', f'--json {err}')

    def log(text: str) -> None:
        print(f'[de_benchmark] {text}', flush=True)

    session = BenchmarkSession(args.quick, args.calibration, args.profile, log)
    rows: list[Row] = []
    t0 = time.monotonic()
    try:
        for k, name in enumerate(names):
            log(f'({k + 1}/{len(names)}) {name}')
            rows.extend(MEASUREMENTS[name](session))
    except RunError as err:
        return fail('de_benchmark', err)
    finally:
        session.close()
    print(format_table(rows))
    missed = [r.name for r in rows if r.ok is False]
    print(f'{len(rows)} rows in {time.monotonic() - t0:.0f} s; '
          + (f'targets missed: {", ".join(missed)}' if missed else 'every target met'))
    if args.json is not None:
        document = {
            'date': datetime.datetime.now().isoformat(timespec='seconds'),
            'command': command_line('de_benchmark', argv),
            'quick': args.quick, 'machine': machine(),
            'rows': [dataclasses.asdict(r) for r in rows],
        }
        try:
            write_json(args.json, document)
        except OSError as err:
            return fail('de_benchmark', f'--json {args.json}: {err.strerror or err}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
