"""de_identify: refusals, and a short real fit whose parameter file the bench takes."""

import dataclasses
import json

import pytest

from de_bringup.graph.parameters import load_params_file
from de_bringup.replica.tube_identify import identify
from de_bringup.replica.tube_identify import IdentifyError
from de_bringup.replica.tube_identify import objective
from de_bringup.replica.tube_identify import TABLE_II
from de_bringup.tools.de_identify import main as identify_main
from de_hw_sim.models import ModelOptions


def test_objective_is_zero_at_the_paper_and_symmetric_in_log():
    assert objective(TABLE_II) == 0.0
    double = {k: 2.0 * v for k, v in TABLE_II.items()}
    half = {k: 0.5 * v for k, v in TABLE_II.items()}
    assert objective(double) == pytest.approx(objective(half))


@pytest.mark.parametrize('names, budget, match', [
    (('youngs_modulus',), 5, 'parameters must be'),
    (('creep_modulus', 'creep_modulus'), 5, 'distinct'),
    (('creep_modulus',), 0, 'max_evaluations'),
])
def test_bad_requests_are_refused(names, budget, match):
    with pytest.raises(IdentifyError, match=match):
        identify(names, max_evaluations=budget, validate=False)


def test_a_short_fit_writes_a_file_the_bench_takes(tmp_path, capsys):
    out, result = tmp_path / 'tube.yaml', tmp_path / 'ident.json'
    argv = ['--parameters', 'creep_modulus', '--max-evaluations', '2', '--no-validate',
            '--quiet', '--out', str(out), '--json', str(result)]
    assert identify_main(argv) == 0
    text = capsys.readouterr().out
    assert 'sine_0.05' in text and 'cost' in text
    assert 'evaluation   1:' not in text  # --quiet: no line per evaluation
    assert f'`de_identify {" ".join(argv)}`' in out.read_text()  # the command, to rerun it
    document = json.loads(result.read_text())
    assert set(document['parameters']) == {'creep_modulus'}
    params = load_params_file(out, 'bench')
    assert set(params) == {'tube_creep_modulus'}
    options = {f.name for f in dataclasses.fields(ModelOptions)}
    assert set(params) <= options  # the bench node declares every ModelOptions field
    assert identify_main(['--parameters', 'creep_modulus', '--out', str(out)]) == 1
    assert 'exists' in capsys.readouterr().err


def test_the_diagnostics_print_the_numbers_the_readme_quotes(capsys):
    from de_bringup.tools.de_tube_diagnostics import main as diagnostics_main

    assert diagnostics_main([]) == 0
    out = capsys.readouterr().out
    assert 'estimate-age floor at 0.1 Hz: 0.800 %' in out  # README: 0.80 %
    assert "today's tube 0.218 s" in out and 'identified tube 3.530 s' in out  # 0.22 / 3.5 s


@pytest.mark.parametrize('content, match', [
    (None, 'does not exist'),
    ('not json {', 'Expecting value'),
    ('{"fit": 1}', "no 'parameters'"),
    ('{"parameters": {"no_such_field": 1.0}}', 'mapping of TubeConfig fields'),
])
def test_the_diagnostics_refuse_a_bad_identification_in_one_line(tmp_path, capsys, content,
                                                                 match):
    # was: garbage gave a JSONDecodeError traceback, a missing file exited 0
    from de_bringup.tools.de_tube_diagnostics import main as diagnostics_main

    path = tmp_path / 'identification.json'
    if content is not None:
        path.write_text(content)
    assert diagnostics_main(['--identification', str(path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f'de_tube_diagnostics: error: --identification {path}')
    assert match in err and len(err.splitlines()) == 1


def test_the_diagnostics_say_what_a_directory_or_a_device_is(tmp_path, capsys):
    from de_bringup.tools.de_tube_diagnostics import main as diagnostics_main

    for path in (tmp_path, '/dev/zero'):
        assert diagnostics_main(['--identification', str(path)]) == 1
        assert 'is not a regular file' in capsys.readouterr().err
