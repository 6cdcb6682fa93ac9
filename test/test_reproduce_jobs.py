"""
``de_reproduce --jobs N``: worker processes that each run many scenarios give the serial
numbers; the runs start calibrations first, then the longest first.
"""

import json

import pytest

from de_bringup.scenarios.reproduce import expected_walls
from de_bringup.scenarios.reproduce import main as reproduce_main
from de_bringup.scenarios.reproduce import select
from de_bringup.scenarios.reproduce import start_order


def test_expected_walls_are_the_run_lines_of_a_results_page(tmp_path):
    page = tmp_path / 'RESULTS.md'
    page.write_text('# Results\n\n### `stack_fig7`\n\nA run.\n\n'
                    'Run: 5.2 s wall for 0.9 s sim (real-time factor 0.17); bag `b`.\n\n'
                    '### `tube_calibration`\n\nRun: 8.0 s wall for 80 s sim; bag `c`.\n')
    assert expected_walls(page) == {'stack_fig7': 5.2, 'tube_calibration': 8.0}
    assert expected_walls(tmp_path / 'none.md') == {}


def test_calibrations_start_first_then_the_longest_runs():
    names = select([], ['stack_fig7', 'tube_open_sine_0.05', 'stack_fig10_3pc_ekf'])
    walls = {'stack_fig7': 5.0, 'stack_fig10_3pc_ekf': 30.0, 'tube_open_sine_0.05': 9.0,
             'tube_calibration': 8.0}
    assert start_order(names, walls) == ['tube_calibration', 'stack_fig10_3pc_ekf',
                                         'tube_open_sine_0.05', 'stack_fig7']
    # a run the page does not know (a new scenario) may be long: it starts before known ones
    del walls['stack_fig7']
    assert start_order(names, walls) == ['tube_calibration', 'stack_fig7',
                                         'stack_fig10_3pc_ekf', 'tube_open_sine_0.05']


def _documents(printed: str) -> dict:
    return {d['scenario']: d for d in json.loads(printed.split('de_reproduce:')[0])}


@pytest.mark.ros
def test_workers_running_scenarios_one_after_another_give_the_serial_numbers(tmp_path,
                                                                             capsys):
    """Three scenarios on two workers: one worker runs two of them, each bag as in serial."""
    only = ['smoke', 'cross_stack_pi_strain', 'stack_fig8_3pc_ekf']
    docs = {}
    for jobs in (1, 2):
        out = tmp_path / f'jobs{jobs}'
        assert reproduce_main(['--only', *only, '--jobs', str(jobs), '--out',
                               str(out / 'RESULTS.md'), '--bags', str(out / 'bags'),
                               '--json']) == 0
        docs[jobs] = _documents(capsys.readouterr().out)
    assert set(docs[2]) == set(only)
    for name in only:
        serial, parallel = (
            {m: v for m, v in docs[j][name]['metrics'].items() if m != 'real_time_factor'}
            for j in (1, 2))
        assert parallel == serial, name  # to the last bit
        assert (tmp_path / 'jobs2' / 'bags' / f'{name}.log').is_file()  # each run's output
