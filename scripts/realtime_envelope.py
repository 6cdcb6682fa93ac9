#!/usr/bin/env python3
"""
The real-time envelope of this host: which block sizes and watchdog timeouts hold real time.

For each rig and block size it runs ``./de run ... --realtime`` for ``--duration`` seconds
(optionally starting ``--starts`` Python processes during the run, as a user starting
``de_setpoint`` would), and reads from the bench's ``run complete`` line what the hardware would
have seen: blocks, late blocks, watchdog trips, blocks at the safe command, the real-time factor.
For the stack it also records a bag and gives the field energy's spread (std over the last
``--window`` seconds, at the last setpoint of Fig. 8's steps 6.75 / 18.75 / 12 mJ, spread over
the run) beside the same run in lockstep at the same block size. Prints a Markdown table
(docs/RUNNING.md, "The real-time envelope"); ``--json FILE`` writes the rows.

    python scripts/realtime_envelope.py --rigs tube stack --duration 20
    python scripts/realtime_envelope.py --rigs tube --block-sizes 32 --starts 20 --duration 60
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
DE = str(ROOT / 'de')  # --checkout chooses another
STACK_FS = 20000.0
TUBE_FS = 1024.0
FIG8 = ((0.0, 6.75e-3), (0.4, 18.75e-3), (0.8, 12.0e-3))  # s, J: Fig. 8's steps, spread out

# the workspace's environment, as ./de sets it up (scripts/bootstrap.sh)
WORKSPACE = f'export DE_ROOT={ROOT}; . {ROOT}/scripts/bootstrap.sh; de_bootstrap >/dev/null; '
# A process start as de_setpoint's: Python, rclpy, a DDS participant joining the rig's domain.
START = ('import rclpy, numpy, scipy, time; rclpy.init(); n = rclpy.create_node("start_probe"); '
         'time.sleep(0.5); n.destroy_node(); rclpy.shutdown()')

HEALTH = re.compile(r'real-time health: (\d+) blocks, (\d+) late, (\d+) watchdog trip\(s\), '
                    r'(\d+) block\(s\) at the safe command')
COMPLETE = re.compile(r'run complete: (\d+) blocks, ([\d.e+-]+) s sim in ([\d.]+) s wall '
                      r'\(real-time factor ([\d.e+-]+)\), (\d+) timeout')


def count_of(line: str, name: str) -> int:
    m = re.search(rf'(\d+) {name}', line)
    return int(m.group(1)) if m else 0


def tube_nodes(block: int, calibration: Path, timeout: float) -> list[str]:
    period = block / TUBE_FS
    return ['bench', 'fft_estimator', 'pi_controller', 'setpoint_waveform',
            '-p', 'bench:transducer=tube', '-p', 'bench:power_stage=hva',
            '-p', f'bench:block_size={block}', '-p', f'bench:command_timeout={timeout}',
            '-p', f'fft_estimator:hop={block}',
            '--params-file', f'fft_estimator:{calibration}',
            '-p', 'setpoint_waveform:quantity=0', '-p', 'setpoint_waveform:shape=sine',
            '-p', 'setpoint_waveform:offset=0.0003', '-p', 'setpoint_waveform:amplitude=0.0002',
            '-p', 'setpoint_waveform:frequency=0.2', '-p', f'setpoint_waveform:period={period}']


def stack_nodes(block: int, timeout: float) -> list[str]:
    period = block / STACK_FS
    times = '[' + ','.join(f'{t:g}' for t, _ in FIG8) + ']'
    values = '[' + ','.join(f'{u:g}' for _, u in FIG8) + ']'
    return ['bench', 'ekf_estimator', 'smc_controller', 'setpoint_waveform',
            '-p', 'bench:transducer=stack', '-p', 'bench:power_stage=flyback',
            '-p', f'bench:sample_rate={STACK_FS:g}', '-p', f'bench:block_size={block}',
            '-p', 'bench:mechanics=blocked', '-p', 'bench:blocked_strain=0.0',
            '-p', f'bench:command_timeout={timeout}', '-p', 'bench:lockstep_timeout=5.0',
            '-p', 'smc_controller:law=three_point', '-p', 'smc_controller:adaptive=true',
            '-p', 'smc_controller:peak_current=8.0', '-p', 'smc_controller:peak_current_min=4.0',
            '-p', 'setpoint_waveform:quantity=4', '-p', 'setpoint_waveform:shape=steps',
            '-p', f'setpoint_waveform:step_times={times}',
            '-p', f'setpoint_waveform:step_values={values}',
            '-p', f'setpoint_waveform:initial={FIG8[0][1]:g}',
            '-p', f'setpoint_waveform:period={period}',
            '-p', f'setpoint_waveform:lead={4 * period}']


def energy_spread(bag: Path, window: float) -> dict:
    """The stack's field energy from the bag: std over the last ``window`` s, low fraction."""
    code = (
        'import json, sys, numpy as np\n'
        'from de_bringup.analysis.series import read_series\n'
        f'e = read_series(sys.argv[1], "/truth", ["energy"])\n'
        't = e["t"] - e["t"][0]; u = e["energy"]\n'
        f'last = t >= t[-1] - {window}\n'
        'settled = t >= 0.1\n'
        'print(json.dumps({"energy_std_mJ": float(np.std(u[last])) * 1e3,'
        ' "energy_mean_mJ": float(np.mean(u[last])) * 1e3,'
        ' "below_1mJ_pct": float(np.mean(u[settled] < 1e-3)) * 100.0}))\n')
    out = subprocess.run(['bash', '-c', WORKSPACE + 'exec python -c "$0" "$1"', code, str(bag)],
                         capture_output=True, text=True, timeout=300)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {'energy_error': (out.stdout + out.stderr)[-300:]}


def run_one(rig: str, block: int, timeout: float, args, calibration: Path | None,
            realtime: bool, tmp: Path) -> dict:
    nodes = (tube_nodes(block, calibration, timeout) if rig == 'tube'
             else stack_nodes(block, timeout))
    bag = tmp / f'{rig}_{block}_{timeout:g}_{"rt" if realtime else "ls"}_{time.monotonic_ns()}'
    cmd = [DE, 'run', *nodes, '--duration', str(args.duration), '--bag', str(bag)]
    if realtime:
        cmd.append('--realtime')
        if args.tolerate:
            cmd.append('--tolerate-fallbacks')
        if args.scheduling:
            cmd += ['--scheduling', args.scheduling]
    started = time.monotonic()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    lines: list[str] = []
    starts_done = 0
    first_progress = None
    os.set_blocking(proc.stdout.fileno(), False)
    while proc.poll() is None:
        chunk = proc.stdout.readline()
        if chunk:
            lines.append(chunk)
            if first_progress is None and ('bench released' in chunk
                                           or chunk.startswith('wall ')):
                first_progress = time.monotonic()
        else:
            time.sleep(0.01)
        if realtime and args.starts and first_progress is not None:
            gap = (args.duration - 2.0) / args.starts
            if starts_done < args.starts and time.monotonic() - first_progress >= starts_done * gap:
                subprocess.Popen(['bash', '-c', WORKSPACE + 'exec python -c "$0"', START],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                starts_done += 1
    lines.extend(proc.stdout.read().splitlines(keepends=True))
    text = ''.join(lines)
    row = {'rig': rig, 'block_size': block, 'block_ms': block / (TUBE_FS if rig == 'tube'
                                                                  else STACK_FS) * 1e3,
           'timeout_ms': timeout * 1e3, 'mode': 'real time' if realtime else 'lockstep',
           'starts': starts_done, 'exit': proc.returncode, 'wall_s': time.monotonic() - started,
           'scheduling': args.scheduling or 'default'}
    done = [ln for ln in lines if COMPLETE.search(ln)]
    health = [ln for ln in lines if ln.startswith('real-time health: ')]
    if done:
        m = COMPLETE.search(done[-1])
        row.update(blocks=int(m.group(1)), rtf=float(m.group(4)))
    if health:  # the runner's line (de_run since the health counts): blocks, late, trips, 0 V
        m = HEALTH.search(health[-1])
        if m:
            row.update(blocks=int(m.group(1)), late=int(m.group(2)), trips=int(m.group(3)),
                       safe_blocks=int(m.group(4)))
    elif done:  # an older bench: its run-complete line, one error line per trip
        row.update(trips=sum('no command for' in ln for ln in lines),
                   safe_blocks=count_of(done[-1], 'safe blocks'),
                   late=count_of(done[-1], 'blocks late'))
    else:
        row['error'] = text[-500:]
    if rig == 'stack' and bag.exists():
        row.update(energy_spread(bag, args.window))
    return row


def table(rows: list[dict]) -> str:
    head = ('| rig | block | timeout | mode | starts | blocks | late | watchdog trips | '
            'at 0 V | RTF | energy std (last window) | below 1 mJ | exit |')
    out = [head, '| ' + ' | '.join(['---'] * 13) + ' |']
    for r in rows:
        blocks = r.get('blocks', 0)
        safe = r.get('safe_blocks', 0)
        energy = (f'{r["energy_std_mJ"]:.3f} mJ (mean {r["energy_mean_mJ"]:.2f})'
                  if 'energy_std_mJ' in r else '-')
        low = f'{r["below_1mJ_pct"]:.1f} %' if 'below_1mJ_pct' in r else '-'
        out.append(
            f'| {r["rig"]} | {r["block_size"]} ({r["block_ms"]:.3g} ms) | '
            f'{r["timeout_ms"]:.3g} ms | {r["mode"]} | {r["starts"]} | {blocks} | '
            f'{r.get("late", "-")} | {r.get("trips", "-")} | '
            f'{safe} ({100.0 * safe / blocks if blocks else 0:.1f} %) | '
            f'{r.get("rtf", float("nan")):.3g} | {energy} | {low} | {r["exit"]} |')
    return '\n'.join(out)


def calibrate(tmp: Path) -> Path:
    bag = tmp / 'cal'
    subprocess.run([DE, 'scenario', 'tube_calibration', '--bag', str(bag)], check=True,
                   stdout=subprocess.DEVNULL, timeout=900)
    return bag / 'calibration.yaml'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split('\n\n', 1)[1])
    parser.add_argument('--rigs', nargs='+', choices=('tube', 'stack'), default=['tube', 'stack'])
    parser.add_argument('--duration', type=float, default=20.0, help='s per run (default 20)')
    parser.add_argument('--block-sizes', type=int, nargs='+',
                        help='samples per block (default: tube 16 32 64, stack 10 20 40 100)')
    parser.add_argument('--timeouts', type=float, nargs='+', default=[0.0],
                        help='bench command_timeout, s (0: 1.5 block periods; default 0)')
    parser.add_argument('--starts', type=int, default=0,
                        help='Python processes started during each real-time run (default 0)')
    parser.add_argument('--window', type=float, default=0.5,
                        help='stack: the energy spread over the last S s (default 0.5)')
    parser.add_argument('--lockstep', action='store_true',
                        help='stack: also the same run in lockstep (the spread to compare with)')
    parser.add_argument('--tolerate', action='store_true',
                        help='pass --tolerate-fallbacks to de_run (keeps the exit 0)')
    parser.add_argument('--json', type=Path, help='also write the rows here')
    parser.add_argument('--scheduling', choices=('fifo', 'nice', 'none'),
                        help="de_run --scheduling (default: de_run's own)")
    parser.add_argument('--checkout', type=Path,
                        help='run the ./de of another checkout (a before/after comparison)')
    args = parser.parse_args(argv)
    if args.checkout is not None:
        global DE
        DE = str(args.checkout.resolve() / 'de')
    rows = []
    with tempfile.TemporaryDirectory(prefix='envelope_') as tmpdir:
        tmp = Path(tmpdir)
        calibration = calibrate(tmp) if 'tube' in args.rigs else None
        for rig in args.rigs:
            sizes = args.block_sizes or ([16, 32, 64] if rig == 'tube' else [10, 20, 40, 100])
            for block in sizes:
                for timeout in args.timeouts:
                    modes = [True] + ([False] if args.lockstep and rig == 'stack' else [])
                    for realtime in modes:
                        row = run_one(rig, block, timeout, args, calibration, realtime, tmp)
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
