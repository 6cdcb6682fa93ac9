"""One pass over a bag: every topic an analysis asks for, as the per-topic reads give them."""

import math

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader

from de_bringup.analysis.series import plot_data
from de_bringup.analysis.series import read_series
from de_bringup.analysis.stack import read_run
from de_bringup.analysis.tube import load_samples
from de_bringup.analysis.tube import load_tube_run
from de_bringup.analysis.tube import load_tube_run_and_samples
from de_rosbag.reader import read_topics
from de_rosbag.typestore import BagError
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate

BLOCK, RATE, BLOCKS = 4, 1024.0, 12
FIELDS = {
    '/voltage': ['index', 'data', 'sample_rate'],
    '/current': ['data'],
    '/truth': ['last_index', 'displacement', 'capacitance', 'header.stamp'],
    '/strain': ['last_index', 'displacement'],
    '/command': ['last_index', 'voltage', 'mode'],
    '/setpoint': ['quantity', 'value'],
}


def _stamped(msg, ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def write_tube_run(path, storage: str) -> None:
    """
    A tube run as the recorder writes it: per block samples, truth, estimate, command.

    The topics of one block share a receive time (ties across topics); the estimator skips
    every third block and a setpoint arrives every fifth.
    """
    types = {'/voltage': 'SampleBlock', '/current': 'SampleBlock', '/truth': 'BenchTruth',
             '/strain': 'StrainEstimate', '/command': 'ActuatorCommand',
             '/setpoint': 'Setpoint'}
    writer = BagWriter(path, storage, make_typestore())
    for topic, kind in types.items():
        writer.add_topic(topic, f'de_interfaces/msg/{kind}')
    for b in range(BLOCKS):
        first, last = b * BLOCK, b * BLOCK + BLOCK - 1
        ns = round(last / RATE * 1e9)
        msgs = [('/voltage', SampleBlock(first_index=first, sample_rate=RATE,
                                         data=[1000.0 + k for k in range(first, last + 1)])),
                ('/current', SampleBlock(first_index=first, sample_rate=RATE,
                                         data=[1e-6 * k for k in range(first, last + 1)])),
                ('/truth', BenchTruth(last_index=last, displacement=1e-5 * b,
                                      capacitance=6e-10 + 1e-12 * b))]
        if b % 3:
            msgs.append(('/strain', StrainEstimate(last_index=last, displacement=1.1e-5 * b,
                                                   covariance=[1.0])))
        msgs.append(('/command', ActuatorCommand(last_index=last, voltage=10.0 * b)))
        if b % 5 == 0:
            msgs.append(('/setpoint', Setpoint(quantity=0, value=2e-4 + 1e-5 * b)))
        for topic, msg in msgs:  # a SampleBlock is stamped at its first sample
            stamp = round(first / RATE * 1e9) if topic in ('/voltage', '/current') else ns
            assert writer.write(topic, ns, serialize_message(_stamped(msg, stamp)))
    writer.close()


def _same(a: dict, b: dict) -> None:
    # exact here and below: float64 copies of what the bag holds, written by the same code
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_one_pass_returns_what_the_per_topic_reads_return(tmp_path, storage):
    bag = tmp_path / 'bag'
    write_tube_run(bag, storage)
    together = read_topics(bag, FIELDS)
    assert list(together) == list(FIELDS)
    for topic, fields in FIELDS.items():
        _same(together[topic], read_series(bag, topic, fields))
    assert together['/voltage']['data'].size == BLOCKS * BLOCK
    assert together['/strain']['t'].size == sum(1 for b in range(BLOCKS) if b % 3)


def test_every_analysis_scans_the_bag_once(tmp_path, monkeypatch):
    bag = tmp_path / 'bag'
    write_tube_run(bag, 'mcap')
    scans = []
    original = AnyReader.messages

    def counted(self, *args, **kwargs):
        scans.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(AnyReader, 'messages', counted)
    for analysis in (load_tube_run, load_samples, load_tube_run_and_samples, read_run):
        scans.clear()
        analysis(bag)
        assert len(scans) == 1, analysis.__name__


def test_run_and_samples_in_one_pass_are_the_two_loads(tmp_path):
    bag = tmp_path / 'bag'
    write_tube_run(bag, 'sqlite3')
    run, samples = load_tube_run_and_samples(bag)
    alone = load_tube_run(bag)
    for field in ('index', 'laser', 'command', 'self_sensed', 'capacitance', 'reference'):
        np.testing.assert_array_equal(getattr(run, field), getattr(alone, field))
    _same(samples, load_samples(bag))


def test_a_tube_run_aligns_the_topics_read_together(tmp_path):
    bag = tmp_path / 'bag'
    write_tube_run(bag, 'mcap')
    run = load_tube_run(bag)
    np.testing.assert_array_equal(run.index, np.arange(BLOCKS) * BLOCK + BLOCK - 1)
    np.testing.assert_array_equal(run.laser, 1e-5 * np.arange(BLOCKS))
    np.testing.assert_array_equal(run.command, 10.0 * np.arange(BLOCKS))
    missing = np.arange(BLOCKS) % 3 == 0  # blocks the estimator skipped
    assert np.isnan(run.self_sensed[missing]).all()
    np.testing.assert_array_equal(run.self_sensed[~missing], 1.1e-5 * np.arange(BLOCKS)[~missing])
    assert np.isnan(run.capacitance).all()  # no /capacitance in this bag
    # the setpoint in force: the newest one stamped not later than the block
    np.testing.assert_array_equal(run.reference, 2e-4 + 1e-5 * (np.arange(BLOCKS) // 5 * 5))
    samples = load_samples(bag)
    np.testing.assert_array_equal(samples['current'], 1e-6 * np.arange(BLOCKS * BLOCK))
    np.testing.assert_array_equal(samples['index'], np.arange(BLOCKS * BLOCK))


def test_a_missing_topic_is_named_unless_it_is_optional(tmp_path):
    bag = tmp_path / 'bag'
    write_tube_run(bag, 'mcap')
    with pytest.raises(BagError, match=r'no topic /capacitance \(topics: /command, /current'):
        read_topics(bag, {'truth': ['displacement'], 'capacitance': ['capacitance']})
    read = read_topics(bag, {'truth': ['displacement'], 'capacitance': ['capacitance']},
                       optional=['capacitance'])
    assert read['/capacitance']['t'].size == 0 and read['/capacitance']['capacitance'].size == 0
    assert read['/truth']['displacement'].size == BLOCKS
    with pytest.raises(BagError, match='no fields given'):
        read_topics(bag, {'truth': []})
    with pytest.raises(BagError, match="has no field 'nope'"):
        read_topics(bag, {'truth': ['displacement'], 'command': ['nope']})
    assert math.isnan(load_tube_run(bag).capacitance[0])


def test_plot_and_csv_show_a_setpoint_from_when_it_was_in_force(tmp_path):
    # A real-time bag: data in system time; one setpoint stamped 0 by an older de_setpoint
    # ("from the next estimate"), one stamped at its send, one stamped ahead (--in 2).
    bag, t0 = tmp_path / 'bag', 1_798_179_079_000_000_000
    writer = BagWriter(bag, 'mcap', make_typestore())
    writer.add_topic('/setpoint', 'de_interfaces/msg/Setpoint')
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    for k in range(40):
        ns = t0 + k * 250_000_000
        assert writer.write('/truth', ns, serialize_message(_stamped(BenchTruth(), ns)))
    for stamp, received, value in ((0, t0 + 1_000_000_000, 1e-4),
                                   (t0 + 3_000_000_000, t0 + 3_004_000_000, 2e-4),
                                   (t0 + 7_000_000_000, t0 + 5_000_000_000, 3e-4)):
        msg = _stamped(Setpoint(quantity=0, value=value), stamp)
        assert writer.write('/setpoint', received, serialize_message(msg))
    writer.close()
    shown = read_series(bag, 'setpoint', ['value', 'header.stamp'], setpoints_in_force=True)
    # stamp 0: at its arrival; stamped at the send: its arrival 4 ms later (it cannot apply
    # before); stamped ahead: its stamp
    assert list(shown['t'] - t0 * 1e-9) == pytest.approx([1.0, 3.004, 7.0], abs=1e-6)
    assert list(shown['header.stamp'][:1]) == [0.0]  # the stamp itself is still there
    assert read_series(bag, 'setpoint', ['value'])['t'][0] == 0.0  # the analyses' view
    data = plot_data(bag, [('setpoint', 'value'), ('truth', 'displacement')])
    assert data.bag_time  # one time axis, from the bag's start
    assert list(data.series[0].t) == pytest.approx([1.0, 3.004, 7.0], abs=1e-6)


def test_a_bag_of_one_rig_in_a_namespace_is_found_under_the_root_names():
    # was: de_scenario --external-bench --namespace /act1 recorded /act1/voltage, ... and the
    # analyses asked for /voltage (a traceback after the whole run)
    from de_rosbag.reader import rig_namespace

    rig = {'/act1/voltage', '/act1/current', '/act1/truth', '/rosout'}
    assert rig_namespace(rig, ['/voltage', '/truth']) == '/act1'
    assert rig_namespace({'/voltage', '/act1/voltage'}, ['/voltage']) == ''  # the root is there
    two = {'/act1/voltage', '/act2/voltage'}
    assert rig_namespace(two, ['/voltage']) == ''  # which rig: not guessed
