"""
``de_run --rigs N``: N copies of a rig, in one graph or each in a process and DDS
domain of its own (``--rig-processes``) with a bag each. Real ``de_run`` processes, short
lockstep runs, on domains 74 .. 77: the rigs record what one rig alone records, a rig that
fails is named while the others' bags are complete, a taken domain and a bad N are refused,
and SIGINT or SIGTERM to the runner stops every rig.
"""

import os
import re
import signal
import subprocess

import numpy as np
import pytest

from de_bringup.analysis.series import read_series
from de_bringup.graph.rig_processes import progress_sim_time
from de_bringup.graph.rig_processes import rig_domains
from de_bringup.graph.de_run import build_arg_parser
from de_bringup.graph.de_run import numbered_rigs
from de_bringup.graph.progress import progress_line
from de_bringup.graph.spec import RunError
from de_bringup.graph.de_run import spec_from_args
from support.processes import de_run
from support.processes import executable

DOMAIN = 74  # this test's domains: 74 .. 77

# The tube bench under a constant 800 V through the amplifier model: the truth has measurement
# noise (seeded), so equal series mean the same run sample for sample.
RIG = ['bench', 'constant_command', '-p', 'bench:transducer=tube', '-p', 'bench:power_stage=hva',
       '-p', 'bench:block_size=32', '-p', 'constant_command:voltage=800.0']


# On the domains no test squats on, the listening before a run (de_run's domain check, 5 s by
# default) only costs time: 1 s here; the check itself is tested with both domains taken.
QUICK_CHECK = ('--domain-check', '1')


def truth(bag, topic):
    return read_series(bag, topic, ['displacement', 'force', 'charge'])


# -- without a graph ------------------------------------------------------------------------

@pytest.mark.parametrize('lockstep', [True, False])
def test_the_combined_progress_reads_each_childs_progress_line(lockstep):
    line = progress_line(12.375, 60.0, 3.0, lockstep=lockstep)
    assert progress_sim_time(line) == 12.375
    assert progress_sim_time('bench released') is None
    assert progress_sim_time('de_run: 60 s sim in 3.20 s wall (real-time factor 19)') is None


def test_rigs_are_numbered_under_the_namespace():
    assert numbered_rigs(3) == ('/rig1', '/rig2', '/rig3')
    assert numbered_rigs(2, 'fleet') == ('/fleet/rig1', '/fleet/rig2')
    assert numbered_rigs(1, '/a/b/') == ('/a/b/rig1',)


def test_rig_k_runs_on_the_base_domain_plus_k_minus_1_within_0_to_232():
    assert rig_domains('74', 4) == (74, 75, 76, 77)
    assert rig_domains('', 2) == (0, 1)
    assert rig_domains('229', 4) == (229, 230, 231, 232)
    with pytest.raises(RunError, match=r'230 \.\. 233: a domain id must be 0 \.\. 232; set '
                                       r'ROS_DOMAIN_ID to 0 \.\. 229'):
        rig_domains('230', 4)
    with pytest.raises(RunError, match='not a whole number'):
        rig_domains('seven', 2)


@pytest.mark.parametrize('count', ['0', '-2', '2.5', 'four'])
def test_a_bad_number_of_rigs_is_refused(count, capsys):
    with pytest.raises(SystemExit) as info:
        build_arg_parser().parse_args([*RIG, '--duration', '1', '--rigs', count])
    assert info.value.code == 2
    assert f"expected a whole number of rigs >= 1, got '{count}'" in capsys.readouterr().err


def test_rigs_in_one_process_are_one_graph_and_are_not_recorded(tmp_path):
    args = build_arg_parser().parse_args([*RIG, '--duration', '1', '--rigs', '2',
                                          '--namespace', '/fleet'])
    spec = spec_from_args(args)
    assert spec.rigs == ('/fleet/rig1', '/fleet/rig2') and spec.namespace == ''
    args = build_arg_parser().parse_args([*RIG, '--duration', '1', '--rigs', '2',
                                          '--bag', str(tmp_path / 'b')])
    with pytest.raises(RunError, match='--bag with --rigs needs --rig-processes'):
        spec_from_args(args)


def test_rigs_in_one_process_cannot_have_parameters_of_their_own(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('/**/bench:\n  ros__parameters:\n    seed: 1\n'
                      '/rig2/bench:\n  ros__parameters:\n    seed: 2\n')
    args = build_arg_parser().parse_args([*RIG, '--duration', '1', '--rigs', '2',
                                          '--params-file', f'bench:{params}'])
    with pytest.raises(RunError, match='rigs in one process share theirs; add --rig-processes'):
        spec_from_args(args)


# -- real processes -------------------------------------------------------------------------

@pytest.mark.ros
def test_rigs_in_processes_record_what_one_rig_alone_records(tmp_path):
    alone = de_run(*RIG, '--duration', '0.5', '--namespace', '/rig1',
                   '--bag', str(tmp_path / 'alone'), domain=DOMAIN)
    assert alone.returncode == 0, alone.stderr
    done = de_run(*RIG, '--duration', '0.5', '--rigs', '3', '--rig-processes', *QUICK_CHECK,
                  '--bag', str(tmp_path / 'fleet'), domain=DOMAIN + 1)
    assert done.returncode == 0, done.stderr
    for k, domain in enumerate((75, 76, 77), start=1):
        assert f'rig{k}: /rig{k} on ROS_DOMAIN_ID {domain}' in done.stdout
    assert re.search(r'^de_run: 3 rigs x 0\.5 s sim in [0-9.]+ s wall from the first bench '
                     r'release to the last end', done.stdout, re.M), done.stdout
    assert sorted(p.name for p in (tmp_path / 'fleet').iterdir()) == ['rig1', 'rig2', 'rig3']
    reference = truth(tmp_path / 'alone', '/rig1/truth')
    assert len(reference['displacement']) == 16  # 0.5 s of 32-sample blocks at 1024 Hz
    for k in (1, 2, 3):
        # each rig in its own namespace, and lockstep makes it the lone rig's run exactly
        series = truth(tmp_path / 'fleet' / f'rig{k}', f'/rig{k}/truth')
        for field, values in reference.items():
            np.testing.assert_array_equal(series[field], values)


@pytest.mark.ros
def test_a_failing_rig_is_named_and_the_others_bags_are_complete(tmp_path):
    params = tmp_path / 'bench.yaml'
    params.write_text('/**/bench:\n  ros__parameters:\n    seed: 3\n'
                      '/rig2/bench:\n  ros__parameters:\n    sample_rate: -5.0\n')
    done = de_run(*RIG, '--params-file', f'bench:{params}', '--duration', '0.5', '--rigs', '2',
                  '--rig-processes', *QUICK_CHECK, '--bag', str(tmp_path / 'fleet'),
                  domain=DOMAIN + 2)
    assert done.returncode == 1
    failure = [line for line in done.stderr.splitlines() if line.startswith('de_run: error:')]
    assert len(failure) == 1, done.stderr
    assert 'rig2 (ROS_DOMAIN_ID 77) exited with status 1' in failure[0]
    assert 'sample_rate' in failure[0]
    assert 'de_run: the other rigs completed: rig1' in done.stderr
    assert re.search(r'^de_run: 1 rig x 0\.5 s sim in ', done.stdout, re.M), done.stdout
    assert len(truth(tmp_path / 'fleet' / 'rig1', '/rig1/truth')['force']) == 16


def start_squatter(domain):
    """A bench alone on ``domain``, up once it waits for a commander."""
    squatter = subprocess.Popen([executable('de_hw_sim', 'bench')],
                                env={**os.environ, 'ROS_DOMAIN_ID': str(domain)},
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in squatter.stderr:
        if 'waiting to start' in line:
            break
    return squatter


@pytest.mark.ros
def test_a_domain_in_use_is_refused_before_any_rig_starts(tmp_path):
    # Both domains taken: the check ends as soon as it has heard a node on each (an event),
    # within a deadline no busy host reaches; a free domain would cost the whole listening time
    # and leave the verdict to how fast discovery was.
    squatters = [start_squatter(domain) for domain in (DOMAIN + 2, DOMAIN + 3)]
    try:
        done = de_run(*RIG, '--duration', '0.5', '--rigs', '2', '--rig-processes',
                      '--domain-check', '60', '--bag', str(tmp_path / 'fleet'),
                      domain=DOMAIN + 2)
    finally:
        for squatter in squatters:
            squatter.send_signal(signal.SIGINT)
        for squatter in squatters:
            squatter.wait(timeout=10)
    assert done.returncode == 1
    assert ('ROS_DOMAIN_ID 76 is in use (/bench); ROS_DOMAIN_ID 77 is in use (/bench): each rig '
            'needs a free domain') in done.stderr
    assert not (tmp_path / 'fleet').exists()


@pytest.mark.parametrize('seconds', ['0', '-1', '61', 'nan', 'soon'])
def test_a_domain_check_out_of_range_is_refused(seconds, capsys):
    with pytest.raises(SystemExit):
        build_arg_parser().parse_args(['bench', '--duration', '1', '--rigs', '2',
                                       '--rig-processes', '--domain-check', seconds])
    assert f"expected wall seconds in (0, 60], got '{seconds}'" in capsys.readouterr().err


def wait_until_every_rig_records(proc, rigs):
    """
    Read the runner's output until each rig's recorder is connected to its ``truth`` and a
    combined progress line has come after that (the slowest rig advanced past it); the pids.
    """
    pids, connected = [], set()
    for line in proc.stdout:
        pids += [int(p) for p in re.findall(r'\(pid (\d+)\)', line)]
        for k in range(1, rigs + 1):
            if f'rig{k}: ' in line and 'connected publishers' in line and \
                    f'/rig{k}/truth 1' in line:
                connected.add(k)
        if len(connected) == rigs and line.startswith('sim '):
            return pids
    raise AssertionError(f'the runner ended before every rig recorded: {sorted(connected)}')


@pytest.mark.ros
@pytest.mark.parametrize('stop', [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_stops_every_rig_and_each_bag_is_closed(tmp_path, stop):
    proc = subprocess.Popen([executable('de_bringup', 'de_run'), *RIG, '--duration', '600',
                             '--rigs', '2', '--rig-processes', *QUICK_CHECK,
                             '--bag', str(tmp_path / 'fleet')],
                            env={**os.environ, 'ROS_DOMAIN_ID': str(DOMAIN)},
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        pids = wait_until_every_rig_records(proc, 2)
    except BaseException:
        proc.kill()
        raise
    proc.send_signal(stop)  # the runner only, not its process group
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert len(pids) == 2
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    for k in (1, 2):
        assert len(truth(tmp_path / 'fleet' / f'rig{k}', f'/rig{k}/truth')['force']) > 0


@pytest.mark.ros
def test_rigs_in_one_process_run_to_their_end():
    done = de_run(*RIG, '--duration', '0.5', '--rigs', '2', domain=DOMAIN)
    assert done.returncode == 0, done.stderr
    assert re.search(r'^de_run: 0\.5 s sim in ', done.stdout, re.M), done.stdout
