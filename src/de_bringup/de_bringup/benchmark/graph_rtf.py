"""
Real-time factors (sim s / wall s) of the closed loops as graphs in lockstep: the tube loop
of the tube Eq. 12 scenario (recorded; one process and one process per node) and the stack loop
(1 ms and 1-sample blocks), each beside the smoke loop at the same rate and block size.
"""

from __future__ import annotations

from de_bringup.benchmark.report import row
from de_bringup.benchmark.report import Row
from de_bringup.benchmark.session import BenchmarkSession
from de_bringup.benchmark.session import smoke_nodes
from de_bringup.benchmark.session import STACK_FS
from de_bringup.benchmark.session import TUBE_BLOCK
from de_bringup.benchmark.session import TUBE_FS
from de_bringup.graph.runner import NodeSpec
from de_bringup.graph.runner import RunSpec


def measure_tube_rtf(session: BenchmarkSession) -> list[Row]:
    """The tube loop's real-time factors, one process and one per node (target >= 30)."""
    duration = 5.0 if session.quick else 60.0
    loop = session.tube_loop()
    # Not reported: the first tube loop of a process ran ~25 % slower than the same loop
    # later in the same process (24 vs 32, twice), which is not the steady state measured.
    session.run('tube_warm_up', RunSpec(nodes=loop, duration=min(duration, 10.0)))
    rows = []
    for separate, tag in ((False, 'one_process'), (True, 'separate_processes')):
        smoke = session.run(f'smoke_{tag}', RunSpec(
            nodes=smoke_nodes(TUBE_FS, TUBE_BLOCK), duration=duration,
            bag=session.bag(f'smoke_{tag}'), separate_processes=separate))
        tube = session.run(f'tube_{tag}', RunSpec(nodes=loop, duration=duration,
                                                  bag=session.bag(f'tube_{tag}'),
                                                  separate_processes=separate))
        rows.append(row(f'tube_rtf_{tag}', tube.real_time_factor, 'x real time',
                        smoke.real_time_factor, f'smoke loop, {tag.replace("_", " ")}',
                        low=30.0, note=f'{duration:g} s sim, recorded'))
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
    """The stack loop's real-time factors, 1 ms blocks (target >= 1) and 1-sample blocks."""
    rows = []
    quick = session.quick
    for block, duration, tag, low in ((20, 0.05 if quick else 0.5, '1ms_blocks', 1.0),
                                      (1, 0.005 if quick else 0.05, '1_sample_blocks', None)):
        smoke = session.run(f'smoke_20kHz_{tag}', RunSpec(
            nodes=smoke_nodes(STACK_FS, block), duration=duration))
        stack = session.run(f'stack_{tag}', RunSpec(nodes=stack_nodes(block), duration=duration))
        rows.append(row(f'stack_rtf_{tag}', stack.real_time_factor, 'x real time',
                        smoke.real_time_factor, f'smoke loop, 20 kHz, {block}-sample blocks',
                        low=low, note=f'{duration:g} s sim, one process, not recorded'))
    return rows
