"""
``de_identify converter``: the flyback turns ratio from the paper's Fig. 9 cut-offs.

The search is held to an analytic optimum (cut-offs ~ 1 / n, the BCM packet power's law at
v_DE >> n V_in), the refusals to their messages, and the command line to a short real fit on
the replica whose fitted 2PC cut-offs land near the paper's; the rows of one step on two Dask
workers equal those run here.
"""

import json
import math

import pytest

from de_bringup.scenarios.stack_energy import FIG9_PAPER_CUTOFF
from de_bringup.sweep.engine import parallel_map
from de_bringup.tools import de_identify as di

# A model converter: each cut-off inversely proportional to n, with today's ratios between rows
TODAY = {'2pc4': 270.0, '2pc8': 535.0, '3pc': 440.0}  # Hz at n = 2000


def _model(n):
    return {row: {'cutoff_frequency': f * 2000.0 / n} for row, f in TODAY.items()}


def test_the_objective_is_zero_at_the_paper_and_counts_relative_misses():
    assert di.converter_objective(FIG9_PAPER_CUTOFF) == 0.0
    high = {k: 2.0 * v for k, v in FIG9_PAPER_CUTOFF.items()}
    low = {k: 0.5 * v for k, v in FIG9_PAPER_CUTOFF.items()}
    assert di.converter_objective(high) == pytest.approx(3.0 * math.log(2.0) ** 2)
    assert di.converter_objective(low) == pytest.approx(di.converter_objective(high))


def test_the_search_finds_the_least_squares_turns_ratio_of_a_model_converter():
    # log f_row = log(TODAY_row 2000) - log n: least squares in log f is at
    # log n* = mean over the rows of log(TODAY_row 2000 / paper_row)
    expected = math.exp(sum(math.log(TODAY[r] * 2000.0 / FIG9_PAPER_CUTOFF[r])
                            for r in TODAY) / 3.0)
    result = di.identify_converter(tolerance=1e-4, step=1.0, validate=False, rows=_model)
    assert result.optimum == pytest.approx(expected, rel=2e-4)
    assert result.turns_ratio == round(expected)
    assert result.cost_after < result.cost_before


def test_a_bracket_without_the_minimum_is_refused():
    with pytest.raises(di.IdentifyError, match='does not hold the minimum'):
        di.identify_converter((1000.0, 1800.0), validate=False, rows=_model)
    with pytest.raises(di.IdentifyError, match='bracket'):
        di.identify_converter((3000.0, 2000.0), validate=False, rows=_model)


def test_a_short_fit_on_the_replica(tmp_path, capsys):
    out = tmp_path / 'converter.json'
    argv = ['converter', '--bracket', '2300', '2700', '--tolerance', '0.1', '--no-validate',
            '--quiet', '--json', str(out)]
    assert di.main(argv) == 0
    text = capsys.readouterr().out
    assert 'stack_fig9_2pc4_sensor' in text and 'residual' in text
    document = json.loads(out.read_text())
    n = document['turns_ratio']
    assert 2300.0 < n < 2700.0 and n % 10.0 == 0.0
    # the 2PC rows within 15 % of the paper's 200 / 400 Hz (today's n: +35 %)
    for row in ('2pc4', '2pc8'):
        cutoff = document['after'][row]['cutoff_frequency']
        assert abs(cutoff / FIG9_PAPER_CUTOFF[row] - 1.0) < 0.15
    assert di.main(argv) == 1  # the JSON is there now: refused without --force
    assert 'exists' in capsys.readouterr().err
    assert di.main(['--quiet', 'converter']) == 1  # tube options before the subcommand
    assert 'belong to the tube fit' in capsys.readouterr().err


def test_the_rows_of_one_step_on_two_workers_equal_those_run_here():
    here = di.fig9_rows(2500.0, 'sensor'), di.fig8_rows(2500.0)
    with parallel_map(2) as pmap:
        on_dask = di.fig9_rows(2500.0, 'sensor', pmap), di.fig8_rows(2500.0, pmap)
    assert on_dask == here  # to the last bit: the same code on the same machine
    assert list(on_dask[0]) == list(di.CONVERTER_ROWS)
