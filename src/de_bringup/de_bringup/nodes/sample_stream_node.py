"""
The ``sample_stream`` node: the terminal voltage and current as one stamped scalar per sample.

Every sample (every ``decimation``-th by index) of ``voltage`` and ``current`` republished on
``voltage_samples`` / ``current_samples`` as a one-sample ``SampleBlock`` stamped block stamp + k /
``sample_rate``, for plot tools (Foxglove, PlotJuggler). Subscribes like an estimator (reliable,
depth 10), publishes with ``RECORD_QOS``.
"""

from __future__ import annotations

import sys

from de_interfaces.msg import SampleBlock
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import int_param
from de_node_common.qos import DATA_QOS
from de_node_common.qos import RECORD_QOS
from de_node_common.stamps import stamp_ns
from de_node_common.stamps import time_from_ns

# input topic -> output topic
TOPICS = {topics.VOLTAGE: 'voltage_samples', topics.CURRENT: 'current_samples'}
MAX_INDEX = 2**64 - 1  # SampleBlock.first_index is a uint64


def per_sample(first_index: int, first_ns: int, sample_rate: float, n: int,
               decimation: int) -> list[tuple[int, int, int]]:
    """(position, index, stamp ns) of a block's samples whose index ``decimation`` divides."""
    start = (-first_index) % decimation
    return [(k, first_index + k, first_ns + round(k * 1e9 / sample_rate))
            for k in range(start, n, decimation)]


class SampleStreamNode(Node):
    """Republishes ``voltage`` and ``current`` blocks one stamped sample per message."""

    def __init__(self, **kwargs) -> None:
        super().__init__('sample_stream', **kwargs)
        self.declare_parameter('decimation', 1, int_param(
            'publish every n-th sample of the stream (those whose index is a multiple of n), '
            '1 (a count); 1: every sample', 1, 1_000_000, read_only=False))
        self._decimation = self.get_parameter('decimation').value
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.dropped = 0  # blocks with no valid sample rate or an index beyond uint64
        self._rate_said = False
        self._pubs = {}
        for source, target in TOPICS.items():
            self._pubs[source] = self.create_publisher(SampleBlock, target, RECORD_QOS)
            self.create_subscription(
                SampleBlock, source,
                lambda msg, source=source: self._on_block(source, msg), DATA_QOS)
        self.get_logger().info(
            f'{" and ".join(TOPICS)} -> {" and ".join(TOPICS.values())}: one stamped sample per '
            f'message, {self._which()}')

    def _which(self) -> str:
        n = self._decimation
        return 'every sample' if n == 1 else f'the samples whose index is a multiple of {n}'

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name == 'decimation':
                self._decimation = param.value
                self._rate_said = False
        return SetParametersResult(successful=True)

    def _on_block(self, source: str, block: SampleBlock) -> None:
        data = block.data
        problem = ''
        if not block.sample_rate > 0.0:  # also NaN
            problem = f'sample_rate {block.sample_rate!r} Hz gives no sample times'
        elif block.first_index + len(data) - 1 > MAX_INDEX:
            problem = f'first_index {block.first_index} + {len(data)} samples is beyond uint64'
        if problem:
            self.dropped += 1
            self.get_logger().warning(f'{source}: block dropped: {problem} ({self.dropped} '
                                      'dropped so far)', throttle_duration_sec=1.0)
            return
        if not self._rate_said:
            self._rate_said = True
            self.get_logger().info(
                f'{block.sample_rate:g} Hz blocks: {block.sample_rate / self._decimation:g} '
                f'messages/s per topic ({self._which()})')
        pub = self._pubs[source]
        for k, index, ns in per_sample(block.first_index, stamp_ns(block.header.stamp),
                                       block.sample_rate, len(data), self._decimation):
            msg = SampleBlock(first_index=index, sample_rate=block.sample_rate, data=[data[k]])
            msg.header.stamp = time_from_ns(ns)
            msg.header.frame_id = block.header.frame_id
            pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SampleStreamNode, args))

