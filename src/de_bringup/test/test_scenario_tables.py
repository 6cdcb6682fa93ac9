"""
The tables of ``de_scenario`` and the results page say what they mean: a unit for every metric,
the paper's number beside ours, why a check is looser than twice the paper's, how many checks
passed; ``--list`` in columns.
"""

import math
from pathlib import Path
import re

import pytest

from de_bringup.scenarios.run import checks_line
from de_bringup.scenarios.run import format_table
from de_bringup.scenarios.run import get_scenario
from de_bringup.scenarios.run import list_lines
from de_bringup.scenarios.run import SCENARIOS
from de_bringup.scenarios.spec import Check
from de_bringup.scenarios.spec import LOOSE_FACTOR
from de_bringup.scenarios.spec import number_order
from de_bringup.scenarios.spec import Scenario
from de_bringup.scenarios.spec import unit_of

ROOT = Path(__file__).resolve().parents[3]


def test_a_metric_s_unit_comes_from_its_name_its_steps_and_levels_included():
    assert unit_of('energy_std') == 'mJ'
    assert unit_of('settling_time_3') == 'ms' and unit_of('recovery_time_on') == 'ms'
    assert unit_of('recovery_time') == 'ms'
    assert unit_of('time_constant_2_s') == 's'
    # Fig. 6's relative strain error against Fig. 11's strain difference
    assert unit_of('strain_error_1.5kV') == '%' and unit_of('strain_error_2') == '% strain'
    assert unit_of('switching_reduction_2pc8') == '%'
    assert unit_of('no_such_metric') == ''


def test_every_metric_on_the_results_page_has_a_unit():
    page = (ROOT / 'docs' / 'RESULTS.md').read_text()
    sections = page.split('\n### `')[1:]
    assert len(sections) >= 60  # every scenario of both papers
    missing = []
    for section in sections:
        name = section.split('`', 1)[0]
        section = section.split('\n## ', 1)[0]  # not the calibrations and identification after
        rows = re.findall(r'^\| ([a-z][\w.]*) \| ([^|]*) \|', section, flags=re.MULTILINE)
        metrics = [(m, u.strip()) for m, u in rows if m not in ('metric', 'parameter')]
        assert metrics, name
        missing += [f'{name}: {m}' for m, u in metrics if not unit_of(m) or u != unit_of(m)]
    assert not missing, f'{len(missing)} metrics without a unit in spec.UNITS (or a stale ' \
                        'page: ./de reproduce): ' + ', '.join(missing[:10])


def test_a_check_looser_than_twice_the_paper_says_why():
    loose = []
    for name in SCENARIOS:
        scenario = get_scenario(name)
        for check in scenario.checks:
            if check.loose(scenario.paper.get(check.metric)):
                loose.append(name)
                assert check.why, f'{name} {check.metric}: looser than {LOOSE_FACTOR} x the ' \
                                  'paper and no reason given'
    # the ones a reader asked about, and none that is not loose
    assert {'stack_fig8_2pc8_sensor', 'tube_closed_eq12', 'tube_open_square_0.05'} <= set(loose)
    assert 'tube_closed_sine' not in loose  # 1.5 x the paper
    assert 'stack_fig9_3pc_ekf' not in loose  # 0.5 .. 2 x the paper: twice, not looser


def test_how_far_a_check_reaches_from_the_paper():
    assert Check('e', high=0.25).reach(0.05) == pytest.approx(5.0)
    assert Check('f', 200.0, 800.0).reach(400.0) == 2.0
    assert not Check('f', 200.0, 800.0).loose(400.0)
    assert Check('f', 100.0, 500.0).reach(400.0) == 4.0  # the lower bound a quarter of it
    assert math.isnan(Check('e', -0.1, 0.1).reach(None))
    assert math.isnan(Check('e', -0.1, 0.1).reach(0.0))
    assert Check('e', high=0.25).note(0.2) == ''
    assert Check('e', high=0.25, why='because').note(0.05) == \
        "the check is 5 x the paper's number: because"


def _scenario(**extra):
    return Scenario(name='stack_fig8_x', description='a run', nodes=(), duration=1.0,
                    evaluate=lambda bag: {}, **extra)


def test_the_scenario_table_has_units_the_paper_and_the_reason_of_a_loose_check():
    scenario = _scenario(checks=(Check('energy_std', high=0.25, why='the limit cycle'),
                                 Check('settling_time_3', high=10.0)),
                         paper={'energy_std': 0.05}, paper_note='no spread for the 3PC')
    document = {'metrics': {'energy_std': 0.2167, 'settling_time_3': 2.15,
                            'real_time_factor': 0.02},
                'paper': {'energy_std': 0.05},
                'checks': {'energy_std': True, 'settling_time_3': False}}
    lines = format_table(scenario, document).splitlines()
    assert lines[0] == 'stack_fig8_x: a run'
    assert lines[1].split() == ['metric', 'unit', 'ours', 'paper', 'check', 'ok']
    assert lines[2].split() == ['energy_std', 'mJ', '0.2167', '0.05', '<=', '0.25', 'yes', '[1]']
    assert lines[3].split() == ['settling_time_3', 'ms', '2.15', '-', '<=', '10', 'NO']
    assert lines[4].split() == ['real_time_factor', '1', '0.02', '-']
    assert lines[5] == "[1] the check is 5 x the paper's number: the limit cycle"
    assert lines[6] == 'paper: no spread for the 3PC'
    # the columns line up: every unit starts where the header's does
    assert {line.index(unit) for line, unit in zip(lines[1:5], ('unit', 'mJ', 'ms', '1'))} == \
        {lines[1].index('unit')}


def test_the_checks_line_counts_every_check_and_names_the_failed():
    ok = {'scenario': 'a', 'checks': {'x': True, 'y': True}}
    bad = {'scenario': 'b', 'checks': {'x': False}}
    assert checks_line([ok]) == '2 of 2 checks passed'
    assert checks_line([ok, bad]) == '2 of 3 checks passed; failed: b x'
    assert checks_line([]) == '0 of 0 checks passed'
    assert checks_line([ok, bad], name_failed=False) == '2 of 3 checks passed'


def test_the_list_is_two_columns_figures_in_number_order():
    lines = list_lines()
    names = [line.split()[0] for line in lines]
    assert names[0] == 'scenario' and names[-1] == 'main'
    column = len(lines[0]) - len(lines[0].split(None, 1)[1])
    for line in lines:  # every description starts in one column, after a gap
        assert line[column - 2:column] == '  ' and line[column] != ' ', line
    assert 'cross_tube_sliding_open_0.05  ' in lines[names.index('cross_tube_sliding_open_0.05')]
    assert names.index('stack_fig7') < names.index('stack_fig10_3pc_ekf')
    assert names.index('tube_open_sine_0.05') < names.index('tube_open_sine_0.1')
    assert sorted(names[1:-1], key=number_order) == names[1:-1]
    assert set(names[1:-1]) == set(SCENARIOS)


@pytest.mark.ros
def test_a_scenario_run_ends_with_how_many_checks_passed(tmp_path):
    from support.processes import de_scenario

    out = de_scenario('smoke', '--bag', tmp_path / 'smoke')
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    n = len(get_scenario('smoke').checks)
    assert lines[-1] == f'{n} of {n} checks passed'
    assert re.match(r'max_rel_current_error +1 +\S+ +- +<= 1e-09 +yes$',
                    next(line for line in lines if line.startswith('max_rel')))
