"""
A run's progress: the bench's time followed on ``/clock`` (lockstep) or ``voltage`` (real time), and its line.
"""

from __future__ import annotations

import math
import time

from de_interfaces.msg import SampleBlock
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from de_bringup.graph.health import BlockGaps
from de_node_common.qos import CLOCK_QOS
from de_node_common.qos import SAMPLE_INPUT_QOS
from de_node_common.topics import CLOCK


def factor_text(factor: float) -> str:
    """A real-time factor with at least two significant digits (``0.031``, ``1.5``, ``36``)."""
    if not math.isfinite(factor):
        return 'inf'
    if factor == 0.0:
        return '0'
    return f'{factor:.0f}' if factor >= 10.0 else f'{factor:#.2g}'.rstrip('.')


def wall_text(seconds: float) -> str:
    """A wall-time span as a person reads it: ``42 s``, ``3 min 05 s``, ``2 h 10 min``."""
    s = max(0, round(seconds))
    if s < 60:
        return f'{s} s'
    if s < 3600:
        return f'{s // 60} min {s % 60:02d} s'
    return f'{s // 3600} h {s % 3600 // 60:02d} min'


def progress_line(sim: float, duration: float, wall: float, *, lockstep: bool = True) -> str:
    """
    One progress line: lockstep, sim time, real-time factor, wall time left; real time, the bench
    against the wall clock and the time left (all s).
    """
    left = max(duration - sim, 0.0)
    if not lockstep:
        return (f'wall {wall:8.1f} / {duration:g} s   bench at {sim:.3f} s '
                f'({max(wall - sim, 0.0):.2f} s behind)   ETA {wall_text(left)}')
    factor = sim / wall if wall > 0.0 else math.inf
    eta = wall_text(left / factor) if 0.0 < factor < math.inf else 'unknown'
    return (f'sim {sim:8.3f} / {duration:g} s   real-time factor {factor_text(factor)}   '
            f'ETA {eta}')


class Monitor(Node):
    """
    The bench's time per rig (``topics``; ``sim_time`` the slowest): ``/clock`` in lockstep, the
    end of the newest ``voltage`` block in real time, with the blocks missing (``gaps``).
    """

    def __init__(self, topics: tuple[str, ...] = (CLOCK,), *, blocks: bool = False,
                 **kwargs) -> None:
        super().__init__('run_monitor', **kwargs)
        self.topics = tuple(topics)
        self.sim_time = 0.0
        self.last_progress = time.monotonic()
        self._times = dict.fromkeys(self.topics, 0.0)
        self.gaps = {topic: BlockGaps() for topic in self.topics} if blocks else {}
        for topic in self.topics:
            if blocks:
                self.create_subscription(
                    SampleBlock, topic, lambda msg, topic=topic: self._on_block(topic, msg),
                    SAMPLE_INPUT_QOS)
            else:
                self.create_subscription(
                    ClockMsg, topic, lambda msg, topic=topic: self._advance(
                        topic, msg.clock.sec + msg.clock.nanosec * 1e-9), CLOCK_QOS)

    def _on_block(self, topic: str, msg: SampleBlock) -> None:
        self.gaps[topic].see(msg.first_index, len(msg.data))
        self._advance(topic, (msg.first_index + len(msg.data)) / msg.sample_rate
                      if msg.sample_rate > 0.0 else None)

    def _advance(self, topic: str, t: float | None) -> None:
        if t is None:
            return
        self._times[topic] = t
        self.sim_time = min(self._times.values())
        self.last_progress = time.monotonic()

