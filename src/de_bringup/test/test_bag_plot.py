"""
de_bag for a researcher: multi-series plots with the .msg units, ros2-bag-info style info,
header.stamp in CSV.
"""

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64

from de_rosbag.writer import BagWriter
from de_rosbag.typestore import interface_msg_dir
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
from support.processes import de_bag
from support.processes import finish
from support.processes import launch

START_NS = 1_765_831_947_000_000_000  # a wall-clock bag: Dec 15 2026, 20:52:27 UTC
BLOCK, FS = 8, 1000.0                 # samples per block, Hz: one block every 8 ms
BLOCKS = 10


def _stamp(msg, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """
    A rig's bag in system time: 10 blocks of 8 samples at 1 kHz, truth and strain per block,
    two displacement setpoints and one load.
    """
    path = tmp_path_factory.mktemp('bags') / 'rig'
    writer = BagWriter(path, 'mcap', make_typestore())
    for topic, msgtype in (('/truth', 'BenchTruth'), ('/strain', 'StrainEstimate'),
                           ('/voltage', 'SampleBlock'), ('/setpoint', 'Setpoint')):
        writer.add_topic(topic, f'de_interfaces/msg/{msgtype}')
    writer.add_topic('/load', 'std_msgs/msg/Float64')
    period_ns = int(BLOCK / FS * 1e9)
    for topic, value, at in (('/setpoint', 1e-4, 0), ('/setpoint', 3e-4, 5 * period_ns)):
        sp = Setpoint(quantity=Setpoint.DISPLACEMENT, value=value)
        _stamp(sp, START_NS + at)
        writer.write(topic, START_NS + at, serialize_message(sp))
    for b in range(BLOCKS):
        first = START_NS + b * period_ns
        received = first + period_ns  # a block arrives when its last sample is taken
        block = SampleBlock(first_index=b * BLOCK, sample_rate=FS,
                            data=[1000.0 + b * BLOCK + k for k in range(BLOCK)])
        _stamp(block, first)
        writer.write('/voltage', received, serialize_message(block))
        truth = BenchTruth(last_index=(b + 1) * BLOCK - 1, displacement=1e-5 * b, strain=1e-3)
        _stamp(truth, received)
        writer.write('/truth', received, serialize_message(truth))
        # a covariance: rclpy pads an empty one with 4 bytes rosbags refuses (test_limits_check)
        strain = StrainEstimate(last_index=(b + 1) * BLOCK - 1, displacement=1.1e-5 * b,
                                covariance=[0.0])
        _stamp(strain, received)
        writer.write('/strain', received + 1000, serialize_message(strain))
    writer.write('/load', START_NS + 3 * period_ns, serialize_message(Float64(data=0.2)))
    writer.close()
    return path


BAD_SERIES = [
    (('truth:displacement', 'strain'), 'not both'),
    (('truth:',), "'truth:' is no TOPIC:FIELD series"),
    (('truth',), 'give TOPIC:FIELD series'),
    (('truth:nofield',), "no field 'nofield'"),
    (('nope:data',), 'no topic /nope'),
]
STAMP_FIELDS = ['header.stamp', 'header.stamp.sec', 'header.stamp.nanosec']


@pytest.fixture(scope='module')
def cli(bag, tmp_path_factory):
    """
    Every ``de_bag`` command line the tests below give on ``bag``, each a process of its own,
    started at once and collected: key -> completed process; ``cli.out`` the folder of their
    output files (each test checks its own).
    """
    out = tmp_path_factory.mktemp('cli')
    commands = {
        'plot': ('plot', bag, 'truth:displacement', 'strain:displacement', 'voltage:data',
                 'load:data', '-o', out / 'rig.png'),
        'plot one topic': ('plot', bag, 'truth', 'displacement', 'strain', '-o',
                           out / 'old.png'),
        'info': ('info', bag),
        'csv header': ('csv', bag, 'truth', 'header'),
        **{('bad', k): ('plot', bag, *series, '-o', out / f'bad{k}' / 'x.png')
           for k, (series, _) in enumerate(BAD_SERIES)},
        **{('csv', field): ('csv', bag, 'truth', field, 'last_index')
           for field in STAMP_FIELDS},
    }
    for k in range(len(BAD_SERIES)):
        (out / f'bad{k}').mkdir()
    started = {key: launch('de_bag', *args) for key, args in commands.items()}
    done = {key: finish(proc) for key, proc in started.items()}
    done['out'] = out
    return done


def test_units_come_from_the_msg_comments_and_the_topic_table():
    from de_rosbag.units import field_unit
    from de_rosbag.units import load_units
    from de_rosbag.units import resolve_unit

    table = load_units(interface_msg_dir())
    # the units DESIGN.md's message listing and topic table give
    expected = {
        ('BenchTruth', 'displacement', 'truth'): 'm', ('BenchTruth', 'strain', 'truth'): '1',
        ('BenchTruth', 'force', 'truth'): 'N', ('BenchTruth', 'charge', 'truth'): 'C',
        ('StrainEstimate', 'strain_rate', 'strain'): '1/s',
        ('StrainEstimate', 'energy', 'strain'): 'J',
        ('CapacitanceEstimate', 'capacitance', 'capacitance'): 'F',
        ('CapacitanceEstimate', 'resistance', 'capacitance'): 'ohm',
        ('ActuatorCommand', 'voltage', 'command'): 'V',
        ('ActuatorCommand', 'peak_current', 'command'): 'A',
        ('ActuatorCommand', 'power', 'command'): None,
        ('SampleBlock', 'sample_rate', 'voltage'): 'Hz',
        ('SampleBlock', 'data', '/act1/voltage'): 'V',
        ('SampleBlock', 'data', 'current'): 'A', ('SampleBlock', 'first_index', 'current'): None,
        ('SampleBlock', 'header.stamp', 'current'): 's',
    }
    got = {key: field_unit(table, f'de_interfaces/msg/{key[0]}', key[1], key[2])
           for key in expected}
    assert got == expected
    assert field_unit(table, 'std_msgs/msg/Float64', 'data', 'load') == 'N'
    value = field_unit(table, 'de_interfaces/msg/Setpoint', 'value', 'setpoint')
    by_quantity = [resolve_unit(table, 'de_interfaces/msg/Setpoint', value, [q])
                   for q in (Setpoint.DISPLACEMENT, Setpoint.STRAIN, Setpoint.VOLTAGE,
                             Setpoint.FORCE, Setpoint.ENERGY)]
    assert by_quantity == ['m', '1', 'V', 'N', 'J']
    assert resolve_unit(table, 'de_interfaces/msg/Setpoint', value, [0, 2, 0]) == 'm or V'


@pytest.mark.parametrize('comment, unit', [
    (' m, laser sensor (with its noise)', 'm'),
    (' series resistance, ohm (NaN if not estimated)', 'ohm'),
    (' +1 charge, 0 off, -1 discharge, mode POWER', None),
    (' stream index of data[0], counted from 0', None),
    (' kHz', 'kHz'),
    (' true', None),
])
def test_a_unit_is_the_first_comment_part_that_is_an_si_unit(comment, unit):
    from de_rosbag.units import unit_of_comment

    assert unit_of_comment(comment) == unit


def test_plot_data_times_from_the_bag_start_per_sample_with_units(bag):
    from de_bringup.analysis.series import plot_data

    data = plot_data(bag, [('truth', 'displacement'), ('strain', 'displacement'),
                           ('voltage', 'data'), ('setpoint', 'value'), ('load', 'data')])
    assert data.bag_time and data.zero == pytest.approx(START_NS * 1e-9)
    labels = [s.label for s in data.series]
    assert labels == ['/truth:displacement [m]', '/strain:displacement [m]',
                      '/voltage:data [V]', '/setpoint:value [m]', '/load:data [N]']
    volts = data.series[2]
    assert len(volts.t) == BLOCKS * BLOCK  # one point per sample, at its own time
    np.testing.assert_allclose(volts.t, np.arange(BLOCKS * BLOCK) / FS, atol=1e-6)
    np.testing.assert_array_equal(volts.y, 1000.0 + np.arange(BLOCKS * BLOCK))  # exact: copies
    np.testing.assert_allclose(data.series[0].t, (np.arange(BLOCKS) + 1) * BLOCK / FS,
                               atol=1e-6)
    np.testing.assert_allclose(data.series[3].t, [0.0, 5 * BLOCK / FS], atol=1e-6)


def test_plot_puts_one_unit_on_one_axis_with_named_series(bag, cli):
    from de_bringup.analysis.series import parse_series_specs
    from de_bringup.analysis.series import plot_data
    from de_bringup.tools.de_bag import draw_plot

    specs = parse_series_specs(['truth:displacement', 'voltage:data', 'strain:displacement',
                                'setpoint:value'])
    fig = draw_plot(plot_data(bag, specs), 'rig')
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
    # each axis in the prefix of its data: setpoints up to 0.3 mm, 1.0-1.1 kV, 80 ms of bag
    assert legends == [
        ['/truth:displacement [mm]', '/strain:displacement [mm]', '/setpoint:value [mm]'],
        ['/voltage:data [kV]']]
    assert [ax.get_ylabel() for ax in fig.axes] == ['[mm]', 'voltage [kV]']
    assert fig.axes[1].get_xlabel() == 'time since the bag start (ms)'
    assert fig.axes[0].get_shared_x_axes().joined(fig.axes[0], fig.axes[1])
    steps = fig.axes[0].get_lines()[2]
    assert steps.get_drawstyle() == 'steps-post'  # a setpoint holds until the bag's end
    assert steps.get_xdata()[-1] == pytest.approx(BLOCKS * BLOCK / FS * 1e3, abs=1e-2)
    assert steps.get_ydata()[-1] == pytest.approx(0.3)  # 3e-4 m drawn as 0.3 mm
    volts = fig.axes[1].get_lines()[0].get_ydata()
    assert volts.min() == pytest.approx(1.0) and volts.max() == pytest.approx(1.079)

    out, folder = cli['plot'], cli['out']
    assert out.returncode == 0, out.stderr
    # without the setpoint, truth's and strain's 90-99 um set the axis: um
    assert out.stdout == (f'{folder / "rig.png"}: 4 series on 3 axes (\u00b5m, kV, mN), '
                          '101 points\n')
    assert (folder / 'rig.png').read_bytes()[:4] == b'\x89PNG'
    # the one-topic form of before still works: truth's displacement up to 90 um, strain 1
    out = cli['plot one topic']
    assert out.returncode == 0 and '2 series on 2 axes (\u00b5m, 1)' in out.stdout


@pytest.mark.parametrize('unit, values, largest, shown, factor', [
    ('m', [3e-4, 1e-4], 9, 'mm', 1e3),          # the tube's stroke: mm, not 0.0003 m
    ('m', [-4.2e-4], 9, 'mm', 1e3),              # a magnitude, whatever its sign
    ('m', [9e-5], 9, '\u00b5m', 1e6),
    ('V', [1500.0, 0.0], 9, 'kV', 1e-3),
    ('V', [150.0], 9, 'V', 1.0),
    ('A', [1.25e-5, -1.2e-5, np.nan], 9, '\u00b5A', 1e6),  # NaN is no magnitude
    ('F', [6.3e-10], 9, 'nF', 1e9),
    ('J', [0.019], 9, 'mJ', 1e3),
    ('s', [0.06], 0, 'ms', 1e3),                 # a 60 ms run on a ms axis
    ('s', [120.0], 0, 's', 1.0),                 # a time axis never in ks
    ('1', [0.02], 9, '1', 1.0),                  # no prefix to a strain
    ('m or V', [3e-4], 9, 'm or V', 1.0),
    (None, [3e-4], 9, None, 1.0),
    ('m', [np.nan, 0.0], 9, 'm', 1.0),           # nothing to scale by
])
def test_an_axis_takes_the_si_prefix_of_its_largest_value(unit, values, largest, shown,
                                                          factor):
    from de_bringup.analysis.plotting import si_prefix

    got, scale = si_prefix(unit, [np.array(values)], largest=largest)
    assert got == shown and scale == pytest.approx(factor, rel=1e-12)


@pytest.mark.parametrize('k', range(len(BAD_SERIES)),
                         ids=[message for _, message in BAD_SERIES])
def test_plot_bad_series_are_one_line(cli, k):
    out, message = cli[('bad', k)], BAD_SERIES[k][1]
    assert out.returncode == 1 and message in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert not (cli['out'] / f'bad{k}' / 'x.png').exists()


def test_info_gives_start_end_duration_and_rates(cli):
    out = cli['info']
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    fields = dict(line.split(':', 1) for line in lines[:7])
    assert fields['Files'].strip() == 'rig.mcap'
    assert fields['Storage id'].strip() == 'mcap'
    # first message: the setpoint at START_NS; last: the strain of block 9 (10 blocks + 1 us)
    assert fields['Duration'].strip() == '0.080001000 s'
    assert fields['Start'].strip().endswith('(1765831947.000000000)')
    assert fields['Start'].strip().startswith('Dec 1')  # 15 or 16, by the local time zone
    assert fields['End'].strip().endswith('(1765831947.080001000)')
    assert fields['Messages'].strip() == str(3 * BLOCKS + 2 + 1)
    rows = {line.split()[0]: line.split()[1:] for line in lines[lines.index(
        'Topic information:') + 2:]}
    assert rows['/voltage'] == ['10', '125', 'de_interfaces/msg/SampleBlock']  # 1 / 8 ms
    assert rows['/setpoint'] == ['2', '25', 'de_interfaces/msg/Setpoint']  # 1 / 40 ms
    assert rows['/load'] == ['1', '-', 'std_msgs/msg/Float64']


@pytest.mark.parametrize('field', STAMP_FIELDS)
def test_csv_exports_header_stamp(cli, field):
    out = cli[('csv', field)]
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == f't,{field},last_index' and len(lines) == BLOCKS + 1
    values = np.array([[float(v) for v in line.split(',')] for line in lines[1:]])
    stamps_ns = START_NS + (np.arange(BLOCKS) + 1) * int(BLOCK / FS * 1e9)
    expected = {'header.stamp': stamps_ns * 1e-9, 'header.stamp.sec': stamps_ns // 10**9,
                'header.stamp.nanosec': stamps_ns % 10**9}[field]
    np.testing.assert_allclose(values[:, 1], expected, rtol=0, atol=1e-6)


def test_a_field_that_is_no_number_names_the_message_type_as_ros_does(cli):
    out = cli['csv header']
    assert out.returncode == 1
    assert out.stderr == ('de_bag: error: de_interfaces/msg/BenchTruth.header is not a number '
                          'but a message: give one of its fields (header.stamp)\n')
    assert '__msg__' not in out.stderr


def test_stamps_in_another_time_base_count_from_the_first_plotted_message(tmp_path):
    # sim-time stamps (from 2 s) in a bag the recorder stamped with system time
    bag = tmp_path / 'mixed'
    writer = BagWriter(bag, 'mcap', make_typestore())
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    for k in range(5):
        truth = BenchTruth(last_index=k, displacement=1e-5 * k)
        _stamp(truth, 2_000_000_000 + k * 10_000_000)
        writer.write('/truth', START_NS + k * 10_000_000, serialize_message(truth))
    writer.close()
    out = de_bag('plot', bag, 'truth:displacement', '-o', tmp_path / 'x.png')
    assert out.returncode == 0
    assert out.stderr.startswith(f'de_bag: note: {bag}: the stamps are not in the time base')

    from de_bringup.analysis.series import plot_data
    data = plot_data(bag, [('truth', 'displacement')])
    assert not data.bag_time and data.zero == pytest.approx(2.0)
    assert data.end == pytest.approx(0.04)
    np.testing.assert_allclose(data.series[0].t, np.arange(5) * 0.01, atol=1e-9)


def test_a_saved_figure_is_written_and_closed(tmp_path):
    from de_bringup.analysis.plotting import pyplot
    from de_bringup.analysis.plotting import save

    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0.0, 1.0], [0.0, 1.0])
    out = save(fig, tmp_path / 'line.png', dpi=50)
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert fig.number not in plt.get_fignums()  # no figure left open in a long run
    fig, _ = plt.subplots()
    with pytest.raises(ValueError):  # a format matplotlib cannot write: closed all the same
        save(fig, tmp_path / 'line.nope', dpi=50)
    assert fig.number not in plt.get_fignums()


@pytest.fixture(scope='module')
def two_rigs(tmp_path_factory):
    """A bag of two rigs side by side, /act1 and /act2: truth per block, act1's setpoint."""
    path = tmp_path_factory.mktemp('bags') / 'two_rigs'
    writer = BagWriter(path, 'mcap', make_typestore())
    for ns in ('/act1', '/act2'):
        writer.add_topic(f'{ns}/truth', 'de_interfaces/msg/BenchTruth')
    writer.add_topic('/act1/setpoint', 'de_interfaces/msg/Setpoint')
    sp = Setpoint(quantity=Setpoint.DISPLACEMENT, value=4e-4)
    _stamp(sp, START_NS)
    writer.write('/act1/setpoint', START_NS, serialize_message(sp))
    period_ns = int(BLOCK / FS * 1e9)
    for b in range(BLOCKS):
        at = START_NS + (b + 1) * period_ns
        for ns, scale in (('/act1', 4e-5), ('/act2', 1.0)):  # act2's numbers are no stroke
            truth = BenchTruth(last_index=(b + 1) * BLOCK - 1, displacement=scale * b)
            _stamp(truth, at)
            writer.write(f'{ns}/truth', at, serialize_message(truth))
    writer.close()
    return path


def test_namespace_plots_that_rigs_topics(two_rigs, tmp_path):
    runs = {ns: launch('de_bag', 'plot', two_rigs, 'truth:displacement', 'setpoint:value',
                       '--namespace', ns, '-o', tmp_path / f'{k}.png')
            for k, ns in enumerate(('act1', '/act1/'))}
    runs['none'] = launch('de_bag', 'plot', two_rigs, 'truth:displacement', '-o',
                          tmp_path / 'none.png')
    runs['bad'] = launch('de_bag', 'plot', two_rigs, 'truth:displacement', '--namespace',
                         'act 1', '-o', tmp_path / 'bad.png')
    done = {key: finish(proc) for key, proc in runs.items()}
    for k, ns in enumerate(('act1', '/act1/')):  # either spelling is the rig /act1
        out = done[ns]
        assert out.returncode == 0, out.stderr
        assert out.stdout == f'{tmp_path / f"{k}.png"}: 2 series on 1 axes (mm), 11 points\n'
        assert (tmp_path / f'{k}.png').read_bytes()[:4] == b'\x89PNG'
    # without it: which namespaces have the topic, in one line, no figure
    out = done['none']
    assert out.returncode == 1 and not (tmp_path / 'none.png').exists()
    assert out.stderr.strip().endswith('no topic /truth; the bag has it under /act1, /act2 '
                                       '(give --namespace /act1)')
    assert len(out.stderr.strip().splitlines()) == 1
    out = done['bad']  # a namespace ROS refuses is refused before the bag is read
    assert out.returncode == 1 and '--namespace' in out.stderr
    assert not (tmp_path / 'bad.png').exists()

    from de_bringup.analysis.series import plot_data
    from de_bringup.tools.de_bag import draw_plot

    data = plot_data(two_rigs, [('truth', 'displacement'), ('setpoint', 'value')], 'act1')
    assert [s.topic for s in data.series] == ['/act1/truth', '/act1/setpoint']
    fig = draw_plot(data, 'two rigs')
    # act1's stroke (up to 0.4 mm) on a mm axis: act2's numbers in the bag do not set it
    assert fig.axes[0].get_ylabel() == '[mm]'
    assert max(fig.axes[0].get_lines()[0].get_ydata()) == pytest.approx(0.36)
