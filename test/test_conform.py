"""
``de_conform`` against running benches: the stand-alone contract driver (test/drivers) passes
every applicable row and each of its ``--break`` flags fails exactly the row of that
obligation; our bench passes in lockstep and in real time for tube/hva, stack/flyback and
rc/ideal. Each bench is a process of its own in a namespace of its own, checked by the
``de_conform`` executable as a user runs it (its ``--json`` rows are what is asserted).
"""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

from support.processes import start
from support.processes import stop
from support.processes import tool

pytestmark = pytest.mark.ros

DRIVER = Path(__file__).resolve().parent / 'drivers' / 'contract_driver.py'
DRIVER_ARGS = ('--rated-voltage', '1500', '--probe', '32:100')  # the driver's own numbers
PHASE = '0.5'  # s of samples per phase
BREAKS = {
    'no_watchdog': 'watchdog',
    'index_gaps': 'index_continuity',
    'unpaired_stamps': 'pairing',
    'no_clip': 'clip',
    'any_commander': 'one_commander',
    'no_probe': 'probe',
}
BENCHES = {
    'tube': ('transducer:=tube', 'power_stage:=hva'),
    'stack': ('transducer:=stack', 'power_stage:=flyback', 'sample_rate:=20000.0',
              'block_size:=200'),
    'rc': ('transducer:=rc', 'power_stage:=ideal'),
}


def conform(namespace, tmp_path, *args):
    """Run de_conform on ``namespace``: (exit status, {obligation: row}, its output)."""
    out = tmp_path / 'rows.json'
    done = tool('de_conform', '--namespace', namespace, '--json', out, '--duration-per-phase',
                PHASE, *args, timeout=180)
    rows = {}
    if out.exists():
        rows = {r['obligation']: r for r in json.loads(out.read_text())['rows']}
    return done.returncode, rows, done.stdout + done.stderr


def failed(rows):
    return {name for name, row in rows.items() if row['status'] == 'FAIL'}


def start_driver(namespace, log, *breaks):
    cmd = [sys.executable, str(DRIVER), '--namespace', namespace, '--probe', '32:100']
    for name in breaks:
        cmd += ['--break', name]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())


def test_the_contract_driver_passes_every_applicable_row_and_stops_at_0_v(namespace, tmp_path):
    with open(tmp_path / 'driver.log', 'w+') as log:
        driver = start_driver(namespace, log)
        try:
            code, rows, text = conform(namespace, tmp_path, *DRIVER_ARGS,
                                       '--stop-command', f'kill -INT {driver.pid}')
            driver.wait(timeout=10)
        finally:
            stop(driver)
    assert code == 0, text
    assert failed(rows) == set(), text
    applicable = {name for name, row in rows.items() if row['status'] == 'pass'}
    assert applicable >= {'stamps', 'cadence', 'command_latency', 'watchdog', 'clip',
                          'one_commander', 'shutdown', 'probe'}, text
    assert rows['shutdown']['measured'].endswith('publishers left'), text
    assert rows['truth']['measured'] == 'NaN: displacement, strain, force'
    assert 'every applicable obligation met' in text


@pytest.mark.parametrize('broken', sorted(BREAKS))
def test_a_broken_driver_fails_exactly_its_row(broken, namespace, tmp_path):
    with open(tmp_path / 'driver.log', 'w+') as log:
        driver = start_driver(namespace, log, broken)
        try:
            code, rows, text = conform(namespace, tmp_path, *DRIVER_ARGS)
        finally:
            stop(driver)
    assert code == 1, text
    assert failed(rows) == {BREAKS[broken]}, text
    assert f'FAIL: {BREAKS[broken]}' in text


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
@pytest.mark.parametrize('bench', sorted(BENCHES))
def test_our_bench_passes(bench, mode, namespace, tmp_path):
    params = list(BENCHES[bench])
    if mode == 'realtime':
        # the default watchdog timeout (1.5 blocks): was 0.25 s, as the default tripped on a
        # shared host when the bench itself stalled (its own lateness counted as silence)
        params += ['lockstep:=false']
    with open(tmp_path / 'bench.log', 'w+') as log:
        proc = start('de_hw_sim', 'bench', namespace, log, *params)
        try:
            # the stop: SIGINT, then the bench's last blocks must show the terminal at 0 V
            code, rows, text = conform(namespace, tmp_path, '--stop-command',
                                       f'kill -INT {proc.pid}')
        finally:
            stop(proc)
        log.seek(0)
        text += '\nbench:\n' + log.read()[-3000:]
    assert code == 0, text
    assert failed(rows) == set(), text
    assert rows['shutdown']['status'] == 'pass', text
    assert rows['cadence']['status'] == ('n/a' if mode == 'lockstep' else 'pass'), text
    assert rows['clip']['status'] == 'pass', text
    assert rows['probe']['status'] == ('pass' if bench == 'tube' else 'n/a'), text
    assert rows['clip_energy']['status'] == ('pass' if bench == 'stack' else 'n/a'), text


def test_no_bench_in_the_namespace_is_one_line_and_exit_1(namespace, tmp_path):
    code, rows, text = conform(namespace, tmp_path, '--wait', '1')
    assert code == 1 and not rows
    assert text.strip().splitlines()[-1].startswith(
        f'de_conform: error: no bench in namespace {namespace} within 1 s: missing '
        f'{namespace}/voltage (publisher)'), text
    assert 'Traceback' not in text


@pytest.mark.parametrize('args', [['--probe', '32'], ['--rated-voltage', '-5'],
                                  ['--namespace', 'a b']])
def test_bad_usage_exits_2_without_a_traceback(args):
    done = tool('de_conform', *args, timeout=60)
    assert done.returncode == 2, done.stderr
    assert 'Traceback' not in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith('de_conform: error:')


def test_help_names_every_option_and_exits_0():
    done = tool('de_conform', '--help', timeout=60)
    assert done.returncode == 0, done.stderr
    for option in ('--namespace', '--rated-voltage', '--probe', '--watchdog-limit',
                   '--stop-command', '--duration-per-phase', '--json'):
        assert option in done.stdout
