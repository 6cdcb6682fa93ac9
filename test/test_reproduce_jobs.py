"""
``de_reproduce``: a serial run writes the page; ``--jobs N``: Dask workers that each run many
scenarios give the serial numbers; the runs start calibrations first, then the longest first;
a run that fails, serially or on Dask, is named at the end and does not stop the others.
"""

import json

import pytest

from de_bringup.graph.spec import RunError
from de_bringup.scenarios.batch import expected_walls
from de_bringup.scenarios.batch import run_all
from de_bringup.scenarios.batch import start_order
from de_bringup.scenarios.reproduce import main as reproduce_main
from de_bringup.scenarios.reproduce import select
from de_bringup.scenarios.results_page import BEGIN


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
def test_a_serial_run_writes_the_page_and_workers_give_its_numbers(tmp_path, capsys):
    """
    One subset serially (the page written, an existing bag directory refused), then with a
    tube run added on two workers (each scenario in a process and a DDS domain of its own, one
    worker running several one after the other; the tube run after its calibration): each
    result as in serial, to the last bit.
    """
    only = ['smoke', 'cross_stack_pi_strain', 'stack_fig8_3pc_ekf']
    serial = tmp_path / 'jobs1'
    page = serial / 'docs' / 'RESULTS.md'
    assert reproduce_main(['--only', *only, '--out', str(page), '--bags', str(serial / 'bags'),
                           '--json']) == 0
    docs = {1: _documents(capsys.readouterr().out)}
    text = page.read_text()
    assert text.startswith('# Results') and BEGIN in text
    assert set(docs[1]) == set(only)
    # an existing bag directory is refused, nothing overwritten
    assert reproduce_main(['--only', 'smoke', '--out', str(page),
                           '--bags', str(serial / 'bags')]) == 1
    assert page.read_text() == text
    parallel = tmp_path / 'jobs2'
    assert reproduce_main(['--only', *only, 'tube_open_sine_0.05', '--jobs', '2', '--out',
                           str(parallel / 'RESULTS.md'), '--bags', str(parallel / 'bags'),
                           '--json']) == 0
    docs[2] = _documents(capsys.readouterr().out)
    # the calibration added, first
    assert set(docs[2]) == {*only, 'tube_open_sine_0.05', 'tube_calibration'}
    # the serial, in-process run of the same scenario (test_tube_scenarios): 0.6931454307 %
    assert docs[2]['tube_open_sine_0.05']['metrics']['error_percent'] == pytest.approx(
        0.6931454307430037, rel=1e-9)
    for name in only:
        ours, theirs = (
            {m: v for m, v in docs[j][name]['metrics'].items() if m != 'real_time_factor'}
            for j in (1, 2))
        assert theirs == ours, name  # to the last bit: the same code on the same machine
    for name in docs[2]:
        assert (parallel / 'bags' / f'{name}.log').is_file()  # each run's output is kept


@pytest.mark.ros
@pytest.mark.parametrize('jobs', [1, 2])
def test_a_failed_run_is_named_at_the_end_and_the_others_run(tmp_path, jobs):
    bags = tmp_path / 'bags'
    bags.mkdir()
    # what makes smoke fail: serially its bag exists already; on Dask its log cannot be opened
    (bags / ('smoke' if jobs == 1 else 'smoke.log')).mkdir()
    ran = []
    with pytest.raises(RunError, match=r'1 run\(s\) failed: smoke: ') as failed:
        for name, document, wall in run_all(['smoke', 'cross_stack_pi_strain'], bags, jobs, {}):
            ran.append(name)
            assert document['scenario'] == name and wall > 0.0
    assert ran == ['cross_stack_pi_strain']
    assert ('exists already' if jobs == 1 else 'IsADirectoryError') in str(failed.value)
