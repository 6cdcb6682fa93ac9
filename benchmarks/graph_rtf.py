"""
Real-time factors (sim s / wall s) of the closed loops in lockstep, the tube loop (one process
and one per node) and the stack loop (1 ms and 1-sample blocks), each beside its smoke loop
at the same rate and block size, with the deliveries per block of each.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses

from benchmarks.deliveries import callback_cpu
from benchmarks.deliveries import callback_row
from benchmarks.deliveries import count_deliveries
from benchmarks.deliveries import delivery_rows
from benchmarks.deliveries import per_block
from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from benchmarks.session import smoke_nodes
from benchmarks.session import STACK_FS
from benchmarks.session import TUBE_BLOCK
from benchmarks.session import TUBE_FS
from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunResult
from de_bringup.graph.spec import RunSpec

COUNTED_TUBE = 5.0  # s sim of the tube runs whose deliveries are counted
COUNTED_STACK_BLOCKS = 100  # blocks of the stack runs whose deliveries are counted
PAIRS = 3  # smoke/loop pairs per real-time-factor row (1 with --quick)


def median_of_pairs(session: BenchmarkSession, tag: str, smoke: Callable[[int], RunSpec],
                    loop: Callable[[int], RunSpec]) -> tuple[RunResult, RunResult, str]:
    """
    The smoke loop (``smoke(k)``) and the loop (``loop(k)``) run alternately ``PAIRS`` times:
    the run of each with the median real-time factor, and a note with every pair's ratio (one
    pair is no measurement on a shared machine).
    """
    pairs = 1 if session.quick else PAIRS
    smokes, loops = [], []
    for k in range(pairs):
        smokes.append(session.run(f'smoke_{tag}' + (f'_{k + 1}' if pairs > 1 else ''),
                                  smoke(k)))
        loops.append(session.run(tag + (f'_{k + 1}' if pairs > 1 else ''), loop(k)))
    ratios = [a.real_time_factor / b.real_time_factor for a, b in zip(loops, smokes)]

    def median(runs: list[RunResult]) -> RunResult:
        return sorted(runs, key=lambda r: r.real_time_factor)[len(runs) // 2]

    note = (f'median of {pairs} alternating smoke/loop pairs (pair ratios '
            f'{", ".join(f"{r:.3g}" for r in ratios)})' if pairs > 1 else 'one pair')
    return median(loops), median(smokes), note


def counted(session: BenchmarkSession, label: str, spec: RunSpec) -> float:
    """Deliveries per block of ``spec`` (one process: every publish is counted here)."""
    with count_deliveries() as deliveries:
        session.run(f'{label}_counted', spec)
    return per_block(deliveries)


def callbacks_timed(session: BenchmarkSession, label: str, spec: RunSpec,
                    blocks: int) -> dict[str, float]:
    """
    Each node's callback CPU per block of ``spec``, us: a run of its own, as the counting of
    deliveries runs inside the callbacks' publishes and would add to it.
    """
    with callback_cpu() as spent:
        session.run(f'{label}_callbacks_timed', spec)
    return {name: ns * 1e-3 / blocks for name, ns in spent.items()}


def measure_tube_rtf(session: BenchmarkSession) -> list[Row]:
    """The tube loop's real-time factors, one process and one per node, over the smoke loop's."""
    duration = 5.0 if session.quick else 60.0
    blocks = round(duration * TUBE_FS / TUBE_BLOCK)
    loop = session.tube_loop()
    # Not reported: the first tube loop of a process ran ~25 % slower than the same loop
    # later in the same process (24 vs 32, twice), which is not the steady state measured.
    session.run('tube_warm_up', RunSpec(nodes=loop, duration=min(duration, 10.0)))
    rows, bounds = [], []
    for separate, tag in ((False, 'one_process'), (True, 'separate_processes')):
        tube, smoke, pairs = median_of_pairs(
            session, f'tube_{tag}',
            lambda k, tag=tag, separate=separate: RunSpec(
                nodes=smoke_nodes(TUBE_FS, TUBE_BLOCK), duration=duration,
                bag=session.bag(f'smoke_{tag}'), separate_processes=separate),
            lambda k, tag=tag, separate=separate: RunSpec(
                nodes=loop, duration=duration, bag=session.bag(f'tube_{tag}'),
                separate_processes=separate))
        rows.append(row(f'tube_rtf_{tag}', tube.real_time_factor, 'x real time',
                        smoke.real_time_factor, f'smoke loop, {tag.replace("_", " ")}',
                        low=0.5, on='ratio', note=f'{duration:g} s sim, recorded; {pairs}'))
        bounds.append((tag, tube, smoke))
    loop_d = counted(session, 'tube', RunSpec(nodes=loop, duration=COUNTED_TUBE,
                                              bag=session.bag('tube_counted')))
    smoke_d = counted(session, 'smoke_tube', RunSpec(
        nodes=smoke_nodes(TUBE_FS, TUBE_BLOCK), duration=COUNTED_TUBE,
        bag=session.bag('smoke_tube_counted')))
    short = round(COUNTED_TUBE * TUBE_FS / TUBE_BLOCK)  # blocks of the short runs
    loop_cpu = callbacks_timed(session, 'tube', RunSpec(
        nodes=loop, duration=COUNTED_TUBE, bag=session.bag('tube_callbacks')), short)
    smoke_cpu = callbacks_timed(session, 'smoke_tube', RunSpec(
        nodes=smoke_nodes(TUBE_FS, TUBE_BLOCK), duration=COUNTED_TUBE,
        bag=session.bag('smoke_tube_callbacks')), short)
    for k, (tag, tube, smoke) in enumerate(bounds):
        rows += delivery_rows(f'tube_{tag}' if k else 'tube', tube, smoke, blocks, loop_d,
                              smoke_d, counted_deliveries=k == 0)
    _, tube, smoke = bounds[0]  # the callbacks are timed in one process
    rows.append(callback_row('tube', tube, smoke, blocks, loop_cpu, smoke_cpu, loop_d, smoke_d))
    return rows





def stack_nodes(block_size: int) -> tuple[NodeSpec, ...]:
    period = block_size / STACK_FS
    bench = {'transducer': 'stack', 'power_stage': 'flyback', 'sample_rate': STACK_FS,
             'block_size': block_size, 'seed': 0, 'lockstep_timeout': 5.0}
    steps = {'quantity': 4, 'shape': 'steps', 'step_times': [0.0, 0.02, 0.04],
             'step_values': [6.75e-3, 18.75e-3, 12.0e-3], 'initial': 6.75e-3,
             'period': period, 'lead': max(4, 20 // block_size) * period}
    smc = {'law': 'three_point', 'adaptive': True, 'peak_current': 8.0,
           'peak_current_min': 4.0}
    return (NodeSpec('bench', bench), NodeSpec('setpoint_waveform', steps),
            NodeSpec('ekf_estimator', {}), NodeSpec('smc_controller', smc))


def measure_stack_rtf(session: BenchmarkSession) -> list[Row]:
    """
    The stack loop's real-time factors over the smoke loop's, 1 ms blocks (also >= 2x real
    time) and 1-sample blocks, and their deliveries per block.
    """
    rows = []
    quick = session.quick
    for block, duration, tag in ((20, 0.05 if quick else 0.5, '1ms_blocks'),
                                 (1, 0.005 if quick else 0.05, '1_sample_blocks')):
        smoke_spec = RunSpec(nodes=smoke_nodes(STACK_FS, block), duration=duration)
        stack_spec = RunSpec(nodes=stack_nodes(block), duration=duration)
        stack, smoke, pairs = median_of_pairs(session, f'stack_{tag}', lambda k: smoke_spec,
                                              lambda k: stack_spec)
        note = f'{duration:g} s sim, one process, not recorded; {pairs}'
        rows.append(row(f'stack_rtf_{tag}', stack.real_time_factor, 'x real time',
                        smoke.real_time_factor, f'smoke loop, 20 kHz, {block}-sample blocks',
                        low=0.6, on='ratio', note=note))
        if block == 20:
            rows.append(row(f'stack_rtf_{tag}_real_time', stack.real_time_factor,
                            'x real time', smoke.real_time_factor,
                            f'smoke loop, 20 kHz, {block}-sample blocks', low=2.0, note=note))
        short = COUNTED_STACK_BLOCKS * block / STACK_FS
        rows += delivery_rows(
            f'stack_{tag}', stack, smoke, round(duration * STACK_FS / block),
            counted(session, f'stack_{tag}', dataclasses.replace(stack_spec, duration=short)),
            counted(session, f'smoke_20kHz_{tag}',
                    dataclasses.replace(smoke_spec, duration=short)))
    return rows
