"""
The ``constant_command`` node: answers every ``voltage`` block with one fixed command (VOLTAGE
or POWER), its last index and stamp; at stop 0 V (:meth:`ConstantCommandNode.command_safe_output`).
"""

from __future__ import annotations

import math
import sys

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from de_node_common import codes
from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.qos import DATA_QOS
from de_node_common.safe_output import CommandOutput
from de_node_common.stamps import last_sample_stamp
from de_node_common.stamps import stamp_ns


class ConstantCommandNode(Node):
    """
    Answers each ``voltage`` block with the configured command; when it stops (SIGINT,
    SIGTERM, the end of a run) it commands 0 V (VOLTAGE, in POWER mode too), then nothing.
    """

    def __init__(self, **kwargs) -> None:
        super().__init__('constant_command', **kwargs)
        self.declare_parameter('mode', codes.MODE_VOLTAGE, ParameterDescriptor(
            description='0: VOLTAGE, 1: POWER (ActuatorCommand.mode)',
            integer_range=[IntegerRange(from_value=codes.MODE_VOLTAGE,
                                        to_value=codes.MODE_POWER, step=1)]))
        self.declare_parameter('voltage', 0.0, ParameterDescriptor(
            description='commanded voltage, V (mode VOLTAGE)',
            floating_point_range=[FloatingPointRange(from_value=-1e5, to_value=1e5)]))
        self.declare_parameter('power', 0, ParameterDescriptor(
            description='+1 charge, 0 off, -1 discharge (mode POWER)',
            integer_range=[IntegerRange(from_value=-1, to_value=1, step=1)]))
        self.declare_parameter('peak_current', 0.0, ParameterDescriptor(
            description='flyback peak magnetizing current I_m,max, A (mode POWER)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=100.0)]))
        self._command = ActuatorCommand()
        self._apply([self.get_parameter(n) for n in ('mode', 'voltage', 'power', 'peak_current')])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._output = CommandOutput(self)
        self._last_stamp_ns: int | None = None  # of the last block answered
        self.create_subscription(SampleBlock, topics.VOLTAGE, self._on_block, DATA_QOS)
        self.get_logger().info(self.describe())

    def describe(self) -> str:
        """The command in force, in words (logged at start and on every change)."""
        c = self._command
        if c.mode == ActuatorCommand.VOLTAGE:
            what = f'VOLTAGE {c.voltage:g} V'
        else:
            action = {1: 'charge', 0: 'off', -1: 'discharge'}[c.power]
            what = f'POWER {c.power:+d} ({action}) at I_m,max {c.peak_current:g} A'
        return f'answering every {topics.VOLTAGE} block with {what} on {topics.COMMAND}'

    def _apply(self, params) -> None:
        for p in params:
            setattr(self._command, p.name, p.value)

    def _on_set_parameters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'voltage' and not math.isfinite(p.value):
                return SetParametersResult(successful=False, reason='voltage must be finite')
        self._apply(p for p in params if p.name in ('mode', 'voltage', 'power', 'peak_current'))
        if hasattr(self, '_output'):  # a live change, not the start
            self.get_logger().info(self.describe())
        return SetParametersResult(successful=True)

    def _on_block(self, block: SampleBlock) -> None:
        if not block.data:
            self.get_logger().warning('voltage: empty block ignored', throttle_duration_sec=1.0)
            return
        self._command.last_index = block.first_index + len(block.data) - 1
        self._command.header.stamp = last_sample_stamp(block)
        self._last_stamp_ns = stamp_ns(self._command.header.stamp)
        self._output.publish(self._command)

    def command_safe_output(self, reason: str) -> bool:
        """Command 0 V (mode VOLTAGE), then nothing; whether every subscriber acknowledged it."""
        return self._output.command_safe_output(reason, self._last_stamp_ns)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(ConstantCommandNode, args))
