"""
The bench's outputs on topics: ``/clock``, ``truth``, ``voltage`` and ``current`` of each block.

A sample block is stamped at its first sample, the truth at the block's last, ``/clock`` at the
block's end: stream index / ``sample_rate`` plus ``offset_ns`` (real time: the start's wall clock).
"""

from __future__ import annotations

import array

from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
from de_node_common.qos import DATA_QOS
from de_node_common.stamps import stamp_of
from de_node_common.topics import CLOCK
from de_node_common.topics import CURRENT
from de_node_common.topics import TRUTH
from de_node_common.topics import VOLTAGE
import numpy as np
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock as ClockMsg

from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.driver import TRUTH_FIELDS


class BlockPublisher:
    """The four publishers of a bench node and their messages."""

    def __init__(self, node, sample_rate: float) -> None:
        self.voltage = node.create_publisher(SampleBlock, VOLTAGE, DATA_QOS)
        self.current = node.create_publisher(SampleBlock, CURRENT, DATA_QOS)
        self.truth = node.create_publisher(BenchTruth, TRUTH, DATA_QOS)
        self.clock = node.create_publisher(ClockMsg, CLOCK, DATA_QOS)
        self.sample_rate = sample_rate
        self.offset_ns = 0  # added to every stamp but /clock's
        self._msg_voltage = SampleBlock(sample_rate=sample_rate)
        self._msg_current = SampleBlock(sample_rate=sample_rate)
        self._msg_truth = BenchTruth()
        self._msg_clock = ClockMsg()

    def publish_clock(self, index: int) -> None:
        """``/clock`` at stream index ``index`` (lockstep)."""
        self._msg_clock.clock = stamp_of(index, self.sample_rate)
        self.clock.publish(self._msg_clock)

    def publish_block(self, out: BlockOutput, first: int, last: int) -> None:
        """Stream indices ``first`` .. ``last`` on ``truth``, ``voltage`` and ``current``."""
        fs = self.sample_rate
        t = out.truth
        truth = self._msg_truth
        truth.last_index = last
        for name in TRUTH_FIELDS:
            setattr(truth, name, getattr(t, name))
        truth.header.stamp = stamp_of(last, fs, self.offset_ns)
        self.truth.publish(truth)
        stamp = stamp_of(first, fs, self.offset_ns)
        for pub, block, data in ((self.voltage, self._msg_voltage, out.voltage),
                                 (self.current, self._msg_current, out.current)):
            block.header.stamp = stamp
            block.first_index = first
            # float64[] is an array.array('d'): filled from the samples' bytes, not per value
            block.data = array.array('d', np.asarray(data, dtype=np.float64).tobytes())
            pub.publish(block)

    def delivered(self) -> bool:
        """True if every subscriber has acknowledged every message published."""
        pubs = (self.clock, self.truth, self.voltage, self.current)
        return all(pub.wait_for_all_acked(Duration(seconds=0)) for pub in pubs)

    def wait_delivered(self, wait: float) -> None:
        """Wait up to ``wait`` s per topic for the blocks' acknowledgements."""
        for pub in (self.voltage, self.current, self.truth):
            pub.wait_for_all_acked(Duration(seconds=wait))
