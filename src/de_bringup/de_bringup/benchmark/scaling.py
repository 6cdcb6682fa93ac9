"""
Scaling: the tube loop with 1, 2, 4 and 8 rigs in one process and one graph; the slowest
rig's real-time factor against one rig's.
"""

from __future__ import annotations

from de_bringup.benchmark.report import row
from de_bringup.benchmark.report import Row
from de_bringup.benchmark.session import BenchmarkSession
from de_bringup.graph.runner import RunSpec

SCALE_RIGS = (1, 2, 4, 8)


def measure_scale(session: BenchmarkSession) -> list[Row]:
    """The slowest rig's real-time factor with 1, 2, 4 and 8 rigs against one rig's."""
    duration = 5.0 if session.quick else 60.0
    loop = session.tube_loop()
    rtf = {}
    for n in SCALE_RIGS:
        rigs = tuple(f'/act{k + 1}' for k in range(n))
        rtf[n] = session.run(f'scale_{n}', RunSpec(nodes=loop, duration=duration,
                                                   rigs=rigs)).real_time_factor
    return [row(f'scale_rtf_{n}_rigs', rtf[n], 'x real time', rtf[1], '1 rig, same sweep',
                note=f'aggregate {n * rtf[n]:.3g}x ({n} x slowest rig); one process, '
                     'not recorded')
            for n in SCALE_RIGS]
