"""
``de_benchmark`` works: two cheap measurements with ``--quick`` give their rows and finite numbers.

Never a wall-clock threshold: the numbers depend on the machine; only their presence, their
finiteness and the table's shape are checked.
"""

import json
import math

import pytest

from benchmarks.deliveries import callback_cpu
from benchmarks.deliveries import callback_row
from benchmarks.deliveries import delivery_rows
from benchmarks.session import smoke_nodes
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec
from benchmarks import de_benchmark as benchmark
from de_self_sensing.ekf_filters import compiled_available

pytestmark = pytest.mark.ros

EKFS = ('compiled', 'unrolled', 'filterpy') if compiled_available() else ('unrolled', 'filterpy')
EXPECTED = {
    'stack_rtf_1ms_blocks', 'stack_rtf_1ms_blocks_real_time', 'stack_rtf_1_sample_blocks',
    'stack_1ms_blocks_deliveries_per_block', 'stack_1ms_blocks_delivery_bound',
    'stack_1_sample_blocks_deliveries_per_block', 'stack_1_sample_blocks_delivery_bound',
    'tube_bench_model_throughput', 'fft_estimator_throughput',
    'fft_estimator_throughput_batched',
    'stack_bench_model_throughput_20', 'stack_bench_model_throughput_1',
} | {f'ekf_{impl}_throughput_{block}' for impl in EKFS for block in (20, 1)}


def test_quick_benchmark_prints_and_writes_its_rows(tmp_path, capsys):
    out = tmp_path / 'bench.json'
    status = benchmark.main(['--quick', '--only', 'cores', 'stack_rtf', '--json', str(out)])
    assert status == 0
    printed = capsys.readouterr().out
    document = json.loads(out.read_text())
    rows = {row['name']: row for row in document['rows']}
    assert set(rows) == EXPECTED
    for row in rows.values():
        assert math.isfinite(row['value']) and row['value'] > 0.0, row
        assert math.isfinite(row['baseline']) and row['baseline'] > 0.0, row
        assert row['ratio'] == pytest.approx(row['value'] / row['baseline']), row
        assert row['baseline_name'] and row['unit']
        assert (row['ok'] is None) == (row['target'] == ''), row
        assert row['name'] in printed
    assert rows['fft_estimator_throughput']['target'] == 'ratio >= 1000'
    assert rows['stack_rtf_1ms_blocks']['target'] == 'ratio >= 0.6'
    assert rows['stack_rtf_1ms_blocks_real_time']['target'] == '>= 2'
    assert rows[f'ekf_{EKFS[0]}_throughput_20']['target'] == 'ratio >= 50'
    assert rows[f'ekf_{EKFS[0]}_throughput_1']['target'] == ''  # the per-call cost, no target
    assert rows['ekf_filterpy_throughput_1']['target'] == ''
    # the smoke loop: the bench publishes voltage, current, truth and /clock, the command
    # comes back; each is delivered to at least one subscription
    smoke_deliveries = rows['stack_1ms_blocks_deliveries_per_block']['baseline']
    assert smoke_deliveries >= 3
    assert rows['stack_1ms_blocks_deliveries_per_block']['value'] > smoke_deliveries
    assert document['quick'] is True
    assert document['machine']['nproc'] >= 1 and document['command'][0] == 'de_benchmark'
    header = next(line for line in printed.splitlines() if line.startswith('measurement'))
    assert header.split()[:3] == ['measurement', 'value', 'unit']


def test_unknown_measurement_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        benchmark.main(['--only', 'nonsense'])
    assert exc.value.code == 2
    assert 'invalid choice' in capsys.readouterr().err


def test_several_rigs_run_in_one_graph_each_on_its_own_clock(namespace):
    rigs = (f'{namespace}_a', f'{namespace}_b')
    spec = RunSpec(nodes=smoke_nodes(1024.0, 32), duration=0.5, rigs=rigs)
    assert spec.clock_topic(rigs[1]) == f'{rigs[1]}/clock'
    result = run(spec, log=lambda _: None)
    assert not result.interrupted and result.sim_time == pytest.approx(0.5)


def test_several_rigs_are_checked():
    nodes = smoke_nodes(1024.0, 32)
    with pytest.raises(RunError, match='distinct absolute'):
        RunSpec(nodes=nodes, duration=1.0, rigs=('/a', '/a'))
    with pytest.raises(RunError, match='cannot be recorded'):
        RunSpec(nodes=nodes, duration=1.0, rigs=('/a', '/b'), bag='x')
    with pytest.raises(RunError, match='either namespace or rigs'):
        RunSpec(nodes=nodes, duration=1.0, rigs=('/a',), namespace='/c')
    assert RunSpec(nodes=nodes, duration=1.0).clock_topic('') == '/clock'


def test_the_benchmark_leaves_the_process_logging_as_it_found_it():
    """It quiets the nodes' INFO lines for its own runs only (a test after it logs INFO)."""
    from rclpy.logging import get_logger_level

    before = get_logger_level('')
    benchmark.main(['--quick', '--only', 'cores'])
    assert get_logger_level('') == before


def test_a_loop_slower_only_by_its_deliveries_is_explained_by_them():
    """Twice the smoke loop's deliveries per block and half its speed: the bound is met (1)."""
    blocks = 100
    smoke = RunResult(sim_time=1.0, wall_time=0.09, counts={}, bag=None)  # 0.9 ms a block
    loop = RunResult(sim_time=1.0, wall_time=0.18, counts={}, bag=None)
    counted, bound = delivery_rows('loop', loop, smoke, blocks, 18.0, 9.0)
    assert (counted.value, counted.baseline) == (18.0, 9.0)
    assert bound.value == pytest.approx(0.5) and bound.baseline == pytest.approx(0.5)
    assert bound.ratio == pytest.approx(1.0)
    assert '100 us' in bound.note  # 0.9 ms a block over 9 deliveries
    assert len(delivery_rows('loop', loop, smoke, blocks, 18.0, 9.0,
                             counted_deliveries=False)) == 1


def test_a_loops_wall_per_block_is_predicted_from_the_smoke_loops_deliveries_and_cpu():
    """The loop's wall per block predicted from the smoke loop's deliveries and callbacks."""
    blocks = 100
    smoke = RunResult(sim_time=1.0, wall_time=0.09, counts={}, bag=None)  # 900 us a block
    loop = RunResult(sim_time=1.0, wall_time=0.18, counts={}, bag=None)  # 1800 us a block
    r = callback_row('loop', loop, smoke, blocks, {'bench': 500.0, 'estimator': 400.0},
                     {'bench': 450.0, 'recorder': 0.2}, 18.0, 9.0)
    assert (r.value, r.baseline) == (900.0, pytest.approx(450.2))
    assert 'bench 500, estimator 400; smoke: bench 450.' in r.note  # recorder < 0.5: left out
    # 900 us / 9 deliveries x 18 + (900 - 450.2) us of callbacks
    assert 'Wall per block 1800 us, predicted 2250 us' in r.note


def test_callback_cpu_is_counted_for_the_node_whose_callback_ran(namespace):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64

    context = Context()
    rclpy.init(context=context)
    try:
        got = []

        def work(msg) -> None:
            got.append(sum(k * k for k in range(20000)))  # some CPU

        with callback_cpu() as spent:
            busy = rclpy.create_node('busy', namespace=namespace, context=context)
            busy.create_subscription(Float64, 'x', work, 10)
        idle = rclpy.create_node('idle', namespace=namespace, context=context)
        idle.create_subscription(Float64, 'x', work, 10)  # created after: not counted
        pub = idle.create_publisher(Float64, 'x', 10)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(busy)
        executor.add_node(idle)
        for _ in range(500):
            if len(got) >= 6:
                break
            pub.publish(Float64(data=1.0))
            executor.spin_once(timeout_sec=0.01)
        assert len(got) >= 6
        assert set(spent) == {'busy'} and spent['busy'] > 0
        executor.shutdown()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('where, match', [
    ('/proc/de_benchmark.json', 'cannot write there'),  # a read-only mount
    ('{tmp}/missing/bench.json', 'does not exist'),
    ('{tmp}', 'a directory'),
])
def test_an_output_that_cannot_be_written_is_refused_before_measuring(tmp_path, capsys, where,
                                                                      match):
    # was: the whole run was measured, then the write traced back
    status = benchmark.main(['--quick', '--only', 'cores', '--json',
                             where.replace('{tmp}', str(tmp_path))])
    out = capsys.readouterr()
    assert status == 1
    assert out.err.startswith('de_benchmark: error: --json ') and match in out.err
    assert '(1/1) cores' not in out.out  # nothing was measured


def test_the_live_view_row_measures_a_served_rig(tmp_path, tube_calibration_file):
    out = tmp_path / 'bench.json'
    assert benchmark.main(['--quick', '--only', 'live', '--calibration',
                           str(tube_calibration_file), '--json', str(out)]) == 0
    rows = {r['name']: r for r in json.loads(out.read_text())['rows']}
    assert set(rows) == {'live_rtf', 'live_server_cpu', 'live_frames_served'}
    # the rig ran with and without the view; the server worked and its client got frames of
    # the rig's own topics (served from the first block: the discovery run came first)
    assert rows['live_rtf']['value'] > 0.0 and rows['live_rtf']['baseline'] > 0.0
    assert rows['live_server_cpu']['target'] == 'ratio <= 0.1'
    assert rows['live_server_cpu']['value'] > 0.0
    assert rows['live_frames_served']['value'] > 0.5 * rows['live_frames_served']['baseline']
