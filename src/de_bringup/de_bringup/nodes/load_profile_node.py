"""
The ``load_profile`` node: a stepwise external load force on ``load``, timed by ``/clock``.

The stack paper's voice-coil drive (001_ecc4d4a109eb0710.txt, Fig. 5) in its force-controlled
use, for load-step scenarios (Fig. 7, Fig. 12): the bench applies the newest ``load`` from its
next block on.
"""

from __future__ import annotations

import math
import sys

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from de_node_common.node_main import run_node

LOAD_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class LoadProfileNode(Node):
    """
    Publishes a stepwise ``load`` force (N, tension positive) against ``/clock``.

    The paper's voice-coil drive (Fig. 5) in its force-controlled use: the force of
    ``step_values[k]`` from ``step_times[k]`` on (``initial`` before the first step). It
    publishes when the value changes, on the ``/clock`` tick at or after the step time; the
    bench applies the newest load from its next block on (one block of latency).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('load_profile', **kwargs)
        self.declare_parameter('step_times', [0.0], ParameterDescriptor(
            description='times of the load steps, s (increasing)', read_only=True))
        self.declare_parameter('step_values', [0.0], ParameterDescriptor(
            description='load force from each step time on, N (tension positive)',
            read_only=True))
        self.declare_parameter('initial', 0.0, ParameterDescriptor(
            description='load force before the first step, N, finite', read_only=True))
        self._times = [float(t) for t in self.get_parameter('step_times').value]
        self._values = [float(v) for v in self.get_parameter('step_values').value]
        if (len(self._times) != len(self._values) or not self._times
                or any(b <= a for a, b in zip(self._times, self._times[1:]))
                or not all(math.isfinite(v) for v in (*self._times, *self._values))):
            msg = ('step_times must be increasing and as many as step_values, all finite; '
                   f'got {self._times} and {self._values}')
            raise ValueError(msg)
        self._initial = float(self.get_parameter('initial').value)
        if not math.isfinite(self._initial):
            msg = f'parameter initial must be a finite force, N, got {self._initial!r}'
            raise ValueError(msg)
        self._last: float | None = None
        self._pub = self.create_publisher(Float64, 'load', LOAD_QOS)
        self.create_subscription(ClockMsg, '/clock', self._on_clock, LOAD_QOS)

    def force_at(self, t: float) -> float:
        """
        The load force in force at sim time ``t``, N.

        :param t: s.
        """
        value = self._initial
        for ts, v in zip(self._times, self._values):
            if t + 1e-12 >= ts:
                value = v
        return value

    def _on_clock(self, msg: ClockMsg) -> None:
        value = self.force_at(msg.clock.sec + msg.clock.nanosec * 1e-9)
        if value != self._last:
            self._last = value
            self._pub.publish(Float64(data=value))


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(LoadProfileNode, args))
