"""
docs/RESULTS.md and the README's results block agree; the page's blocks. (de_reproduce writing
a page, serially and with --jobs: test_reproduce_jobs.py.)
"""

from pathlib import Path

from de_bringup.scenarios.readme_block import readme_block
from de_bringup.scenarios.readme_block import readme_summary
from de_bringup.scenarios.results_page import BEGIN
from de_bringup.scenarios.results_page import END
from de_bringup.scenarios.results_page import NOTES_LEAD
from de_bringup.scenarios.results_page import summary_block

ROOT = Path(__file__).resolve().parents[1]


def test_readme_results_block_is_the_generated_one():
    page = (ROOT / 'docs' / 'RESULTS.md').read_text()
    assert BEGIN in page, 'docs/RESULTS.md has no results block: run ./de reproduce --readme ' \
                          'README.md'
    short = readme_summary(page)
    assert readme_block(ROOT / 'README.md') == short, 'run ./de reproduce --readme README.md'
    assert '| eq12 |' in short and '`stack_fig8_2pc8_ekf`' in short  # both papers are in it
    assert len(short.splitlines()) <= 40  # a summary, the page has the rest


def test_readme_summary_keeps_the_main_rows_and_counts_the_misses():
    def doc(err, paper, ok, reading=None):
        metrics = {'error_percent': err}
        if reading is not None:
            metrics['paper_reading_percent'] = reading
        return {'metrics': metrics, 'paper': {'error_percent': paper},
                'checks': {'error_percent': ok}}
    stack = {'metrics': {'energy_std': 0.2}, 'paper': {'energy_std': 0.3},
             'checks': {'energy_std': True}}
    results = {'tube_closed_eq12': doc(2.5, 1.19, True, 1.0),
               'tube_improved_eq12': doc(0.8, 1.19, True, 0.1),
               'tube_closed_square': doc(9.0, 2.6, False),
               'tube_open_sine_0.02': doc(1.2, 3.16, True),
               'stack_fig8_2pc8_ekf': stack, 'stack_fig8_2pc8_sensor': stack}
    short = readme_summary('# Results\n\n' + summary_block(results) + '\n\nmore text\n')
    assert short.startswith(BEGIN) and short.endswith(END)
    # brackets (paper reading; self-sensing error) left to the page
    # the checks looser than twice the paper's number marked, their notes numbered anew
    assert '| eq12 | 2.5 | 0.8 | - | 1.19 | <= 2.975 yes [1]; <= 1 yes |' in short
    assert '| `stack_fig8_2pc8_ekf` | energy_std | mJ | 0.2 | 0.3 | <= 1.5 yes [2] |' in short
    notes = short.split(NOTES_LEAD)[1]
    assert notes.index("- [1] the check is 2.5 x the paper's number: on this bench") < \
        notes.index("- [2] the check is 5 x the paper's number: the two-point spread")
    assert '[3]' not in short  # the page's note of tube_closed_square's target is not here
    assert 'sine_0.02' not in short and 'sensor' not in short.split('checks')[0].replace(
        'sensor-based', '')
    assert '4 of 5 checks of the summary met; missed: tube_closed_square.' in short


def test_summary_block_puts_ours_beside_the_papers():
    doc = {'metrics': {'error_percent': 2.0}, 'paper': {'error_percent': 3.0},
           'checks': {'error_percent': True}}
    block = summary_block({'tube_closed_sine': doc, 'tube_sensor_sine': {
        'metrics': {'error_percent': 1.0}, 'paper': {'error_percent': 3.0}, 'checks': {}}})
    assert block.startswith(BEGIN)
    # paper's method (paper reading; self-sensing error), improved chain, sensor-based, paper
    assert '| sine | 2 (-; -) | - | 1 | 3 | <= 4.5 yes |' in block
    assert 'Readings.' in block  # which reading the comparison is judged under


def test_summary_block_shows_both_tube_chains_and_readings():
    def doc(err, reading, ss=None):
        m = {'error_percent': err, 'paper_reading_percent': reading}
        if ss is not None:
            m['self_sensing_error_percent'] = ss
        return {'metrics': m, 'paper': {'error_percent': 1.19},
                'checks': {'error_percent': err <= 1.0}}
    block = summary_block({'tube_closed_eq12': doc(2.5, 0.1, 2.8),
                           'tube_improved_eq12': doc(0.8, 0.04, 2.0)})
    assert '| eq12 | 2.5 (0.1; 2.8) | 0.8 (0.04; 2) | - | 1.19 |' in block


def test_a_failed_check_is_reported_like_de_scenario_does():
    from de_bringup.scenarios.results_page import failed_checks

    ok = {'metrics': {}, 'paper': {}, 'checks': {'error_percent': True}}
    bad = {'metrics': {}, 'paper': {}, 'checks': {'error_percent': False, 'x': True}}
    assert failed_checks({'a': ok}) == []
    assert failed_checks({'a': ok, 'tube_closed_square': bad}) == [
        'tube_closed_square: error_percent']


def test_summary_shows_the_switching_reduction_beside_the_papers():
    """Section 5.3: 3PC against 2PC, > 80 % sensor-based, 30 % self-sensing; same window."""
    def doc(f):
        return {'metrics': {'switching_frequency': f}, 'paper': {}, 'checks': {}}
    results = {'stack_fig8_2pc8_sensor': doc(4000.0), 'stack_fig8_2pc4_sensor': doc(5000.0),
               'stack_fig8_3pc_sensor': doc(1000.0), 'stack_fig8_2pc8_ekf': doc(5000.0),
               'stack_fig8_2pc4_ekf': doc(6000.0), 'stack_fig8_3pc_ekf': doc(4500.0),
               'stack_fig13_2pc4_ekf': doc(6300.0), 'stack_fig13_3pc_ekf': doc(0.0)}
    block = summary_block(results)
    # 1 - 1000 / 5000 against 2PC 4 A, 1 - 1000 / 4000 against 2PC 8 A
    assert '| `stack_fig8_3pc_sensor` | switching_reduction | % | 80 | 80 | 0 |  |' in block
    assert '| `stack_fig8_3pc_sensor` | switching_reduction_2pc8 | % | 75 | 80 | -5 |  |' in block
    assert '| `stack_fig8_3pc_ekf` | switching_reduction | % | 25 | 30 | -5 |  |' in block
    assert '| `stack_fig13_3pc_ekf` | switching_reduction | % | 100 | 30 | 70 |  |' in block
    assert 'switching_reduction_2pc8 | ' not in block.split('stack_fig13_3pc_ekf')[1]  # no 8 A
    assert 'stack_fig13_3pc_sensor' not in block  # no runs, no row
    assert 'Fig. 8 sensor-based 4000 / 5000 / 1000' in block
    short = readme_summary('# Results\n\n' + block + '\n')
    assert '| `stack_fig8_3pc_sensor` | switching_reduction | % | 80 | 80 |  |' in short
    assert '| `stack_fig8_3pc_ekf` | switching_reduction | % | 25 | 30 |  |' in short
    assert 'unless the scenario ends in `_sensor`' in short
    assert 'stack_fig13' not in short and '2pc8 |' not in short  # the page has those
