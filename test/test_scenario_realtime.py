"""Scenarios in real time: the same evaluation on a wall-clock bench, health in result.json."""

import json

import pytest

from support.processes import de_run
from support.processes import de_scenario

pytestmark = pytest.mark.ros


def test_the_smoke_scenario_in_real_time_passes_its_checks_and_reports_its_health(tmp_path):
    bag = tmp_path / 'smoke_rt'
    out = de_scenario('smoke', '--realtime', '--bag', bag)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    document = json.loads((bag / 'result.json').read_text())
    assert all(document['checks'].values()), document
    health = document['realtime_health']
    assert health['blocks'] == 64 and health['watchdog_trips'] == 0, health
    assert 'real-time health: ' in out.stdout


def test_a_real_time_bag_is_analysed_from_the_bench_s_sample_0(tmp_path):
    # in system time the first sample is at ~1.8e9 s; the analyses read it from 0 on
    from de_rosbag.reader import read_topics

    bag = tmp_path / 'rt'
    out = de_run('bench', 'constant_command', '--realtime', '--duration', '1', '--bag', bag,
                 timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    raw = read_topics(bag, {'/voltage': ['data'], '/truth': ['charge']})
    based = read_topics(bag, {'/voltage': ['data'], '/truth': ['charge']}, as_run=True)
    assert raw['/voltage']['t'][0] > 1.0e9
    assert based['/voltage']['t'][0] == pytest.approx(0.0, abs=1e-6)
    # the truth of block 0 is stamped at its last sample, 31/1024 s
    assert based['/truth']['t'][0] == pytest.approx(31 / 1024, abs=1e-6)
    assert based['/voltage']['t'][-1] == pytest.approx(1.0 - 1 / 1024, abs=1e-6)


def test_a_scenario_with_blocks_too_short_for_real_time_is_refused_with_the_reason():
    out = de_scenario('stack_fig8_3pc_ekf', '--realtime', timeout=60)
    assert out.returncode == 1
    assert 'cannot run in real time: its bench runs 0.05 ms blocks' in out.stderr
    assert 'Traceback' not in out.stderr
