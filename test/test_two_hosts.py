"""
A rig split over two hosts: the bench on one, estimator, controller and recorder on the other.

Two network namespaces joined by a veth pair stand for the two machines: each has its own
``lo``, one end of the pair with its address and a multicast route (DDS discovery), and
nothing else; the processes in them reach each other only over the pair. DDS discovers across
it with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, and Fast DDS is held to UDPv4
(``FASTDDS_BUILTIN_TRANSPORTS``): two hosts share no memory, so its shared-memory transport
must not carry what the link should. Each side is one process (``two_hosts.py``) running its
nodes as ``de_run`` does. The tests create and remove the namespaces themselves and are
skipped, with the reason, where they cannot (no root, no ``ip``, ``ip netns`` refused).

Marked ``slow`` (about 25 s, 10 s of it in real time): CI runs it, a plain ``./de test``
elsewhere skips it (root ``conftest.py``); ``DE_SLOW=1``, ``-m slow`` or naming this file
runs it.
"""

import json
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import pytest

from de_bringup.analysis.tube import load_tube_run
from de_bringup.analysis.tube import readings
from de_rosbag.opening import closing_bag
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunSpec
from de_bringup.scenarios.tube import BENCH
from de_bringup.scenarios.tube import closed_loop_nodes
from de_bringup.scenarios.tube import PI_GAINS
from de_bringup.scenarios.tube import SETPOINT_GRID
from support.netns import hosts  # noqa: F401 - the fixture
from support.netns import require_netns
from support.netns import TwoHosts
from support.processes import stop

pytestmark = [pytest.mark.ros, pytest.mark.slow]

DRIVER = Path(__file__).with_name('two_hosts.py')
BLOCK = BENCH['block_size'] / BENCH['sample_rate']  # s, 31.25 ms


def start_side(hosts: TwoHosts, host: int, spec: dict, folder: Path,
               name: str) -> subprocess.Popen:
    """Run one side (``two_hosts.py``) in host ``host``; its log goes to folder/name.log."""
    spec = {**spec, 'ready': str(folder / f'{name}.ready'),
            'result': str(folder / f'{name}.json')}
    (folder / f'{name}.spec.json').write_text(json.dumps(spec))
    with open(folder / f'{name}.log', 'w') as log:
        return hosts.exec(host, [sys.executable, str(DRIVER), str(folder / f'{name}.spec.json')],
                          log)


@pytest.fixture(scope='module')
def calibration(tube_calibration_file):
    """The fft_estimator's sensing model from the session's tube calibration run (one host)."""
    require_netns()
    return load_params_file(tube_calibration_file, 'fft_estimator')


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f'{path.stem} exited with {proc.returncode}'
        assert time.monotonic() < deadline, f'{path.stem}: not up within {timeout:g} s'
        time.sleep(0.05)


def _received(bag: Path, topic: str) -> list:
    """(receive time ns, message) of every message on ``topic``."""
    with closing_bag(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages(connections=conns)]


# -- lockstep: the same bag numbers over the link as on one host ---------------------------

LOCKSTEP_DURATION = 40.0  # s sim: 20 s settling (the scenarios' skip), 20 s judged
SKIP = 20.0


def test_lockstep_tube_loop_across_the_link_gives_the_one_host_numbers(
        hosts, calibration, tmp_path):
    nodes = [(n.executable, {**n.parameters, **calibration}
              if n.executable == 'fft_estimator' else dict(n.parameters))
             for n in closed_loop_nodes({'shape': 'multisine'}, 'estimate')]
    # One host: the runner's own graph, in this process (what `./de scenario` runs).
    one_host = tmp_path / 'one_host'
    one = run(RunSpec(nodes=tuple(NodeSpec(e, p) for e, p in nodes),
                      duration=LOCKSTEP_DURATION, bag=one_host),
              log=lambda _: None, progress_every=0.0)
    # Two hosts: the bench alone on one, the rest and the recorder on the other.
    bench = [(e, {**p, 'duration': LOCKSTEP_DURATION, 'hold_start': True, 'lockstep': True})
             for e, p in nodes if e == 'bench']
    far_bag = tmp_path / 'two_hosts'
    near = start_side(hosts, 0, {'nodes': bench, 'release': False}, tmp_path, 'bench_host')
    far = start_side(hosts, 1, {'nodes': [n for n in nodes if n[0] != 'bench'],
                                'release': True,
                                'recorder': {'bag': str(far_bag), 'stamps': 'sim'},
                                'duration': LOCKSTEP_DURATION}, tmp_path, 'far_host')
    assert far.wait(timeout=120.0) == 0, (tmp_path / 'far_host.log').read_text()[-2000:]
    stop(near)
    far_result = json.loads((tmp_path / 'far_host.json').read_text())
    assert far_result['sim_time'] >= LOCKSTEP_DURATION - 1e-9
    # every message of every data topic, as on one host; /diagnostics is each node's report
    # once a second of wall time, as many as the run's wall time holds, on each host its own
    status = '/diagnostics'
    assert ({k: v for k, v in far_result['counts'].items() if k != status}
            == {k: v for k, v in one.counts.items() if k != status})
    assert far_result['counts'][status] >= 1 and one.counts[status] >= 1

    ref, split = load_tube_run(one_host), load_tube_run(far_bag)
    # the same blocks, commands and laser readings, hence the same error readings
    np.testing.assert_array_equal(split.index, ref.index)
    np.testing.assert_array_equal(split.command, ref.command)
    np.testing.assert_array_equal(split.laser, ref.laser)
    numbers = readings(split, SKIP, closed_loop=True)
    assert numbers == readings(ref, SKIP, closed_loop=True)
    assert len(ref.index) == LOCKSTEP_DURATION / BLOCK
    print(f'\ntwo hosts, lockstep: {numbers} on both; one host {one.real_time_factor:.1f} x '
          'real time')


# -- real time: a cut link ----------------------------------------------------------------

SETPOINT = 0.4e-3  # m
SETTLE, CUT, RECOVER = 2.5, 2.0, 2.5  # s wall: before the cut, the cut, after it
MEASUREMENT_TIMEOUT = 1.0  # s, the PI watchdog (default 2 s: it would race a 2 s cut)


def _block_means(received: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Receive time (ns), first index and mean of each voltage block (one probe period)."""
    return (np.array([t for t, _ in received]), np.array([m.first_index for _, m in received]),
            np.array([np.mean(m.data) for _, m in received]))


def test_a_cut_link_leaves_the_bench_at_zero_volts_and_the_loop_resumes_by_itself(
        hosts, calibration, tmp_path):
    bench = {**BENCH, 'lockstep': False, 'hold_start': True, 'duration': 60.0}
    far_nodes = [
        ('fft_estimator', dict(calibration)),
        ('pi_controller', {'feedback': 'estimate', 'quantity': 'displacement', **PI_GAINS,
                           'measurement_timeout': MEASUREMENT_TIMEOUT}),
        ('setpoint_waveform', {'quantity': 0, 'shape': 'constant', 'value': SETPOINT,
                               'clock': 'system', **SETPOINT_GRID})]
    near_bag, far_bag = tmp_path / 'bench_side', tmp_path / 'far_side'
    near = start_side(hosts, 0, {'nodes': [('bench', bench)], 'release': False,
                                 'recorder': {'bag': str(near_bag), 'stamps': 'system'}},
                      tmp_path, 'bench_host')
    far = start_side(hosts, 1, {'nodes': far_nodes, 'release': True,
                                'recorder': {'bag': str(far_bag), 'stamps': 'system'}},
                     tmp_path, 'far_host')
    _wait_for(tmp_path / 'far_host.ready', far, timeout=60.0)
    time.sleep(SETTLE)
    t_cut = time.time_ns()  # system time, as the recorders' stamps
    hosts.cut()
    time.sleep(CUT)
    hosts.restore()
    t_back = time.time_ns()
    time.sleep(RECOVER)
    t_end = time.time_ns()
    # the far side first: stopped after the bench, its watchdog would see that as a cut too
    assert stop(far) == 0
    assert stop(near) == 0
    near_log = (tmp_path / 'bench_host.log').read_text()
    far_log = (tmp_path / 'far_host.log').read_text()
    near_result = json.loads((tmp_path / 'bench_host.json').read_text())
    far_result = json.loads((tmp_path / 'far_host.json').read_text())

    # What the bench did, from the recorder on its own host.
    t, first, mean = _block_means(_received(near_bag, '/voltage'))
    # The loop ran at ~1.6 kV (0.4 mm) before the cut and again after the return: medians of
    # one second, which a missed real-time deadline on a busy machine (the bench's 0 V for a
    # block) does not move.
    before = (t > t_cut - 1e9) & (t < t_cut)
    assert np.median(mean[before]) > 500.0, mean[before]
    assert np.median(mean[(t > t_end - 1e9) & (t < t_end)]) > 500.0
    down = (t > t_cut) & (t < t_back)  # sent from the start of the cut to the link's return
    at_zero = np.abs(mean[down]) < 10.0
    first_zero = int(np.argmax(at_zero))
    # 0 V within two blocks of the cut (the bench's command_timeout is 1.5 blocks), and it
    # stays there while the link is down
    assert at_zero[first_zero] and first_zero <= 2, mean[down][:5]
    assert np.all(at_zero[first_zero:])
    assert near_result['watchdog_trips'] >= 1
    assert 'commanding 0 V until a command arrives' in near_log
    assert 'commands are back: the safe command is released' in near_log

    # The controller's watchdog fired once, on the far side, and the loop came back by itself.
    events = '\n'.join(line for line in (near_log + far_log).splitlines()
                       if 'ERROR' in line or 'back' in line)
    assert far_result['status']['pi_controller']['measurement_timeout'] == 1, events
    assert (f'no measurement accepted for {MEASUREMENT_TIMEOUT:g} s: commanding 0 V'
            in far_log)
    assert 'measurements are back: control resumes from 0 V' in far_log
    truth = _received(near_bag, '/truth')
    t_truth = np.array([tt for tt, _ in truth])
    laser = np.array([m.displacement for _, m in truth])
    for z in (laser[(t_truth > t_cut - 1e9) & (t_truth < t_cut)],  # the second before the cut
              laser[(t_truth > t_end - 1e9) & (t_truth < t_end)]):  # 1.5-2.5 s after the return
        assert abs(np.median(z) - SETPOINT) < 0.05 * SETPOINT, z

    # The far side's recorder lost only blocks the bench sent while the link was down ...
    far_first = np.array([m.first_index for _, m in _received(far_bag, '/voltage')])
    common = (first >= far_first.min()) & (first <= far_first.max())
    lost = first[common][~np.isin(first[common], far_first)]
    assert lost.size > 0 and np.all(np.isin(lost, first[down])), lost
    # ... and not silently: block indices are contiguous by contract, so the loss is one
    # counted jump in the bag, and the estimator names it (a counted discontinuity)
    jumps = np.diff(far_first) // BENCH['block_size'] - 1
    assert np.count_nonzero(jumps) == 1 and jumps.sum() == lost.size
    assert f'stream discontinuity: expected index {lost[0]}, got' in far_log
    print(f'\ntwo hosts, cut link: first 0 V block {first_zero} after the cut; '
          f'{np.count_nonzero(down)} blocks sent while down, {lost.size} lost at the far '
          f'recorder (indices {lost[0]}..{lost[-1] + BENCH["block_size"] - 1}); far status '
          f'{far_result["status"]}')
