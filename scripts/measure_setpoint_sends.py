#!/usr/bin/env python3
"""
Measure de_setpoint on a real-time tube rig: N sends in one run, each in the bag at its time.

Runs ``./de run bench fft_estimator pi_controller --realtime`` (the tube on the HVA, a sensing
model from ``--calibration`` or from a ``tube_calibration`` run made first), sends ``--sends``
setpoints with the installed ``de_setpoint`` at a fixed pace while it runs, and after the run
reads the bag with ``./de bag csv``. One row per send: the exit status, the send's wall time
(process start to exit), where its stamp lies in that interval (the system time of the send,
so it must lie inside), whether the bag holds it, and how long after its stamp the controller
applied it (the first command answering an estimate stamped at or after the setpoint's stamp
that moved by more than ``--moved`` V against the last command before it; one block is
31.25 ms). Then the median and maximum send time, and the time ``./de setpoint --help``
takes through the workspace's front door, which ``./de setpoint`` adds to every send.

Sleeps here set the experiment's real-time timeline (one send every ``--every`` s); nothing
waits a fixed time for an event. Run it from the checkout in a plain shell:
``python3 scripts/measure_setpoint_sends.py`` (it sources the workspace itself). Exit 0 when
every send exited 0, is in the bag at its time and was applied, else 1.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import threading
import time

ROOT = Path(__file__).resolve().parents[1]
DE = str(ROOT / 'de')
TOOL = ROOT / 'install/de_bringup/lib/de_bringup/de_setpoint'
VALUES = (0.3e-3, 0.5e-3, 0.2e-3, 0.4e-3)  # m: steps of 0.1-0.3 mm, up and down


def workspace_env() -> dict[str, str]:
    """The environment ``./de`` runs its tools in (the workspace sourced, localhost DDS)."""
    out = subprocess.run(['bash', '-c', f'DE_ROOT={ROOT}; . {ROOT}/scripts/bootstrap.sh && '
                                        'de_bootstrap >/dev/null 2>&1 && env -0'],
                         capture_output=True, check=True, env=os.environ.copy())
    pairs = (item.split('=', 1) for item in out.stdout.decode().split('\0') if '=' in item)
    return dict(pairs)


def bag_csv(env, bag: Path, topic: str, *fields: str) -> list[dict[str, float]]:
    out = subprocess.run([DE, 'bag', 'csv', str(bag), topic, *fields], capture_output=True,
                         text=True, env=env)
    if out.returncode != 0:
        return []
    rows = csv.DictReader(io.StringIO(out.stdout))
    return [{k: float(v) for k, v in row.items()} for row in rows]


def applied_after(sp_stamp: float, commands: list[dict[str, float]], moved: float) -> float | None:
    """s from the setpoint's stamp to the first command after it that moved (None: none)."""
    before = [c for c in commands if c['header.stamp'] < sp_stamp]
    if not before:
        return None
    last = before[-1]['voltage']
    for c in commands[len(before):]:
        if abs(c['voltage'] - last) > moved:
            return c['header.stamp'] - sp_stamp
        if c['header.stamp'] > sp_stamp + 2.0:
            return None
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--calibration', type=Path,
                        help='the tube sensing model (calibration.yaml; default: a '
                             'tube_calibration run first, ~8 s)')
    parser.add_argument('--sends', type=int, default=10, help='setpoints to send (10)')
    parser.add_argument('--duration', type=float, default=60.0, help='run, s of wall time (60)')
    parser.add_argument('--every', type=float, default=5.0, help='s between sends (5)')
    parser.add_argument('--namespace', default='/sp_measure', help='the rig\'s namespace')
    parser.add_argument('--moved', type=float, default=50.0,
                        help='V a command must move by to count as applied (50)')
    parser.add_argument('--separate-processes', action='store_true',
                        help='one process per node (de_run --separate-processes): each is '
                             'discovered by a new process on its own')
    parser.add_argument('--wait-for', nargs='+', default=[], metavar='NODE',
                        help='de_setpoint --wait-for these nodes (default: none)')
    parser.add_argument('--bag', type=Path, help='where to keep the run\'s bag (default: a '
                                                 'temporary folder)')
    args = parser.parse_args()
    if args.sends < 1 or args.every <= 0 or args.duration < args.every * (args.sends + 1):
        print('measure_setpoint_sends: error: --duration must hold --sends sends every --every '
              's and one more interval', file=sys.stderr)
        return 1
    env = workspace_env()
    work = Path(tempfile.mkdtemp(prefix='measure_setpoint_'))
    cal = args.calibration
    if cal is None:
        subprocess.run([DE, 'scenario', 'tube_calibration', '--bag', str(work / 'cal')],
                       check=True, env=env, stdout=subprocess.DEVNULL)
        cal = work / 'cal' / 'calibration.yaml'
    bag = args.bag or work / 'rt'
    ns = args.namespace
    run = subprocess.Popen(
        [DE, 'run', 'bench', 'fft_estimator', 'pi_controller', '--realtime',
         '--duration', f'{args.duration:g}', '-p', 'bench:transducer=tube',
         '-p', 'bench:power_stage=hva', '--params-file', f'fft_estimator:{cal}',
         '--namespace', ns, '--bag', str(bag)]
        + (['--separate-processes'] if args.separate_processes else []),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    log: list[str] = []
    running = threading.Event()

    def follow():
        for line in run.stdout:
            log.append(line)
            if line.startswith('wall '):
                running.set()

    threading.Thread(target=follow, daemon=True).start()
    if not running.wait(60.0):
        run.kill()
        print('measure_setpoint_sends: error: the rig did not start:\n' + ''.join(log[-10:]),
              file=sys.stderr)
        return 1
    start = time.monotonic()
    sends = []
    for k in range(args.sends):
        time.sleep(max(0.0, start + (k + 1) * args.every - time.monotonic()))
        value = VALUES[k % len(VALUES)]
        t0 = time.time()
        wait_for = ['--wait-for', *args.wait_for] if args.wait_for else []
        out = subprocess.run([str(TOOL), f'{value:g}', '--namespace', ns, *wait_for],
                             capture_output=True, text=True, env=env)
        t1 = time.time()
        sends.append((value, out.returncode, t0, t1, (out.stdout + out.stderr).strip()))
    run.wait()
    setpoints = bag_csv(env, bag, f'{ns}/setpoint', 'value', 'header.stamp')
    commands = bag_csv(env, bag, f'{ns}/command', 'header.stamp', 'voltage')
    help_t0 = time.monotonic()
    subprocess.run([DE, 'setpoint', '--help'], capture_output=True, env=env)
    front_door = time.monotonic() - help_t0
    help_t0 = time.monotonic()
    subprocess.run([str(TOOL), '--help'], capture_output=True, env=env)
    bare_help = time.monotonic() - help_t0

    print(f'{len(sends)} sends of de_setpoint to a real-time tube rig ({args.duration:g} s, '
          f'namespace {ns}); bag {bag}')
    print(f'{"#":>2}  {"value mm":>8}  {"exit":>4}  {"send s":>6}  {"stamp-start s":>13}  '
          f'{"end-stamp s":>11}  {"in bag":>6}  {"applied after ms":>16}  received by')
    ok = run.returncode == 0
    durations = []
    for k, (value, code, t0, t1, text) in enumerate(sends):
        durations.append(t1 - t0)
        mine = [s for s in setpoints if abs(s['value'] - value) < 1e-12
                and t0 - 0.5 <= s['header.stamp'] <= t1 + 0.5]
        stamp = mine[0]['header.stamp'] if mine else None
        inside = stamp is not None and t0 <= stamp <= t1
        delay = applied_after(stamp, commands, args.moved) if stamp is not None else None
        ok = ok and code == 0 and inside and delay is not None
        print(f'{k + 1:>2}  {value * 1e3:>8.2f}  {code:>4}  {t1 - t0:>6.2f}  '
              + (f'{stamp - t0:>13.3f}  {t1 - stamp:>11.3f}  {"yes":>6}' if stamp is not None
                 else f'{"-":>13}  {"-":>11}  {"no":>6}')
              + f'  {"-" if delay is None else f"{delay * 1e3:.0f}":>16}'
              + f'  {text.partition("received by ")[2] if code == 0 else "-"}')
        if code != 0:
            print(f'    {text}')
    print(f'send time: median {statistics.median(durations):.2f} s, max {max(durations):.2f} s '
          f'(the executable); ./de setpoint adds the front door: `./de setpoint --help` '
          f'{front_door:.2f} s against {bare_help:.2f} s for the executable\'s --help')
    print(f'bag: {len(setpoints)} setpoint(s); run exit {run.returncode}: '
          + (log[-1].strip() if log else ''))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
