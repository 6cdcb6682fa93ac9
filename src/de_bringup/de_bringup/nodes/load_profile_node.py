"""
The ``load_profile`` node: a stepwise external load force on ``load``, N, timed by ``/clock``.

The stack paper's voice-coil drive in its force-controlled use (stack Fig. 5; load steps of
Fig. 7, 12): the bench applies the newest ``load`` from its next block on. The steps are a
:class:`de_controllers.waveforms.StepList`, as ``setpoint_waveform``'s.
"""

from __future__ import annotations

import sys

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64

from de_controllers.waveforms import make_waveform
from de_controllers.waveforms import WaveformError
from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import NodeParameterError
from de_node_common.qos import CLOCK_QOS
from de_node_common.qos import DATA_QOS

# A /clock time rebuilt from (sec, nanosec) may fall an ulp short of a step time given in
# seconds: the step counts as reached within this much, s.
_CLOCK_TOLERANCE = 1e-12


class LoadProfileNode(Node):
    """
    Publishes a stepwise ``load`` force (N, tension positive): ``step_values[k]`` from
    ``step_times[k]`` on (``initial`` before), on the ``/clock`` tick at or after the step time.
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
        settings = {n: self.get_parameter(n).value
                    for n in ('step_times', 'step_values', 'initial')}
        try:
            self._steps = make_waveform('steps', settings)
        except (WaveformError, TypeError) as err:
            raise NodeParameterError(f'load steps: {err}') from None
        self._last: float | None = None
        self._pub = self.create_publisher(Float64, topics.LOAD, DATA_QOS)
        self.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, CLOCK_QOS)

    def force_at(self, t: float) -> float:
        """The load force in force at sim time ``t`` (s), N."""
        return float(self._steps.value(t + _CLOCK_TOLERANCE))

    def _on_clock(self, msg: ClockMsg) -> None:
        value = self.force_at(msg.clock.sec + msg.clock.nanosec * 1e-9)
        if value != self._last:
            self._last = value
            self._pub.publish(Float64(data=value))


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(LoadProfileNode, args))
