"""The de_bag command line: tables, CSV and PNG from a bag; one-line errors, no tracebacks."""

import pytest
from rclpy.serialization import serialize_message

from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore
from de_interfaces.msg import BenchTruth
from support.processes import de_bag
from support.processes import tool


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('bags') / 'truth'
    path.with_suffix('.png').write_bytes(b'')  # an output that exists already
    writer = BagWriter(path, 'sqlite3', make_typestore())
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    for k in range(10):
        msg = BenchTruth(last_index=k, strain=0.001 * k)
        msg.header.stamp.sec = k
        writer.write('/truth', k, serialize_message(msg))
    writer.close()
    return path


def test_info_lists_topics_and_counts(bag):
    out = de_bag('info', bag)
    assert out.returncode == 0
    assert '/truth' in out.stdout and ' 10 ' in out.stdout


def test_csv_exports_the_chosen_fields(bag, tmp_path):
    out = de_bag('csv', bag, 'truth', 'strain', 'last_index', '-o', tmp_path / 'x.csv')
    assert out.returncode == 0
    lines = (tmp_path / 'x.csv').read_text().splitlines()
    assert lines[0] == 't,strain,last_index'
    assert len(lines) == 11
    t, strain, index = map(float, lines[4].split(','))
    assert (t, index) == (3.0, 3.0) and strain == pytest.approx(0.003)


def test_plot_writes_a_png(bag, tmp_path):
    out = de_bag('plot', bag, 'truth', 'strain', '-o', tmp_path / 'x.png')
    assert out.returncode == 0
    assert (tmp_path / 'x.png').read_bytes()[:4] == b'\x89PNG'


@pytest.mark.parametrize('args, message', [
    (('info', '/nonexistent/bag'), 'no such bag'),
    (('csv', '{bag}', 'nope', 'x'), 'no topic /nope'),
    (('csv', '{bag}', 'truth', 'nofield'), "no field 'nofield'"),
    (('plot', '{bag}', 'truth', 'strain', '-o', '{bag}.png'), 'exists already'),
    # no output over or into the bag it is read from, --force or not
    (('plot', '{bag}', 'truth', 'strain', '-o', '{bag}/metadata.yaml'), 'lies in the bag'),
    (('csv', '{bag}', 'truth', 'strain', '-o', '{bag}/metadata.yaml', '--force'),
     'lies in the bag'),
    (('csv', '{bag}', 'truth', 'strain', '-o', '{bag}/../truth/new.csv'), 'lies in the bag'),
])
def test_bad_input_gives_one_line_and_status_1(bag, args, message):
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    out = de_bag(*(a.format(bag=bag) for a in args))
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before  # the bag untouched
    assert out.returncode == 1
    assert message in out.stderr
    assert 'Traceback' not in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_an_empty_topic_gives_no_empty_output(tmp_path):
    # was: csv and plot exited 0 with a header-only CSV and an empty figure
    path = tmp_path / 'empty'
    writer = BagWriter(path, 'mcap', make_typestore())
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    writer.close()
    for args, what in ((('csv', path, 'truth', 'strain', '-o', tmp_path / 'x.csv'),
                        'holds no messages: nothing to export'),
                       (('plot', path, 'truth', 'strain', '-o', tmp_path / 'x.png'),
                        'no message on /truth: nothing to plot')):
        out = de_bag(*args)
        assert out.returncode == 1 and what in out.stderr, out.stderr
        assert len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'x.csv').exists() and not (tmp_path / 'x.png').exists()


def test_every_tool_has_help():
    for name in ('de_bag', 'de_run', 'de_scenario'):
        out = tool(name, '--help', timeout=60)
        assert out.returncode == 0 and 'usage:' in out.stdout


def test_info_shows_segments_and_recover_repairs_a_killed_bag(tmp_path):
    from de_rosbag.opening import bag_segments

    bag = tmp_path / 'seg'
    writer = BagWriter(bag, 'mcap', make_typestore(), segment_duration=2.0)
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    for k in range(5):
        writer.write('/truth', k * 1_000_000_000, serialize_message(BenchTruth(last_index=k)))
    writer.close()
    # the state a kill between closing a segment and indexing it leaves
    late = BagWriter(bag / 'seg_3', 'mcap', make_typestore())
    late.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    late.write('/truth', 6_000_000_000, serialize_message(BenchTruth(last_index=6)))
    late.close()
    out = de_bag('info', bag)
    assert out.returncode == 0
    assert '3 closed segment(s), 1 skipped' in out.stdout
    assert 'seg_0.mcap' in out.stdout and 'seg_3' in out.stdout and 'de_bag recover' in out.stdout
    assert out.stderr.strip().splitlines() == [
        f'de_bag: warning: {bag}: skipping seg_3 (closed but not indexed: de_bag recover adds '
        'it)']
    before = {p: p.read_bytes() for p in bag.rglob('*') if p.is_file()}
    out = de_bag('recover', bag)
    assert out.returncode == 0 and out.stdout.startswith(
        f'{bag}: recovered 6 message(s) into {bag}_recovered\n')
    assert {p: p.read_bytes() for p in bag.rglob('*') if p.is_file()} == before
    assert [s.messages for s in bag_segments(tmp_path / 'seg_recovered')] == [6]
    out = de_bag('info', tmp_path / 'seg_recovered')
    assert out.returncode == 0 and out.stderr == '' and ' 6 ' in out.stdout
