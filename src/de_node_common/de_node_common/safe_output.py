"""
A controller's ``command`` output, and the safe command it leaves in force when it stops.

A bench holds the newest command (zero-order hold), so a controller that stops commands the
safe output first (:meth:`CommandOutput.command_safe_output`) and sends nothing after it.
The safe command is ``ActuatorCommand`` mode VOLTAGE, 0 V, whatever mode the controller ran
in (0 V at the HVA's terminal; the flyback's hysteresis control discharges C_p to 0 V), with
``last_index`` :data:`SAFE_LAST_INDEX` = 2^63 - 1: beyond every published block, so a bench
takes it at once and neither counts it as an answer nor steps the lockstep on it. Its stamp
is that of the last accepted input (0 before any). A controller that has published no
command publishes nothing. Rationale: docs/RUNNING.md, "Node processes".
"""

from __future__ import annotations

from de_interfaces.msg import ActuatorCommand
from rclpy.duration import Duration
from rclpy.node import Node

from de_node_common import topics
from de_node_common.codes import SAFE_LAST_INDEX
from de_node_common.qos import DATA_QOS
from de_node_common.stamps import set_stamp

# How long command_safe_output waits for the subscribers' acknowledgement, s.
ACK_TIMEOUT = 0.5
# The name of the controllers' method: run_node and the runner call it on the nodes that have it.
SAFE_OUTPUT_METHOD = 'command_safe_output'


def safe_command(stamp_ns: int | None = None) -> ActuatorCommand:
    """The safe command: mode VOLTAGE, 0 V, ``last_index`` :data:`SAFE_LAST_INDEX`."""
    cmd = ActuatorCommand(mode=ActuatorCommand.VOLTAGE, voltage=0.0,
                          last_index=SAFE_LAST_INDEX)
    set_stamp(cmd.header.stamp, stamp_ns or 0)
    return cmd


class CommandOutput:
    """The ``command`` publisher of a controller node, which sends nothing once it has stopped."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.publisher = node.create_publisher(ActuatorCommand, topics.COMMAND, DATA_QOS)
        self.published = 0  # commands sent, the safe one not included
        self.stopped = False
        self.acknowledged: bool | None = None  # the answer of command_safe_output

    def publish(self, cmd: ActuatorCommand) -> None:
        """Send ``cmd``, unless the safe output has been commanded (then nothing)."""
        if self.stopped:
            return
        self.publisher.publish(cmd)
        self.published += 1

    def command_safe_output(self, reason: str, stamp_ns: int | None = None,
                            ack_timeout: float = ACK_TIMEOUT) -> bool:
        """
        Send the safe command (module docstring) once and stop this output; idempotent.

        Waits up to ``ack_timeout`` s for every matched subscriber to acknowledge it. False
        means "not confirmed yet", not "lost" (DDS acknowledges with its periodic heartbeat).

        :param reason: why the controller stops (``SIGINT``, ``the end of the run``), logged.
        :param stamp_ns: the stamp of the last accepted input, ns (None: 0).
        :returns: True when every subscriber acknowledged, or when this output never sent a
            command; False otherwise.
        """
        if self.stopped:
            return bool(self.acknowledged)
        self.stopped = True
        log = self._node.get_logger()
        if self.published == 0:
            self.acknowledged = True
            log.info(f'stopping ({reason}): no command was sent, so no safe command either')
            return True
        self.publisher.publish(safe_command(stamp_ns))
        subscribers = self.publisher.get_subscription_count()
        self.acknowledged = subscribers > 0 and self.publisher.wait_for_all_acked(
            Duration(nanoseconds=round(ack_timeout * 1e9)))
        said = f'stopping: commanded 0 V (safe output) on {reason}'
        if self.acknowledged:
            log.info(f'{said}, acknowledged by {subscribers} subscriber(s)')
        elif subscribers == 0:
            log.warning(f'{said}, but nothing subscribes to {topics.COMMAND}: no bench heard it')
        else:
            log.info(f'{said}; not yet acknowledged by all of {subscribers} subscriber(s) '
                     f'after {ack_timeout:g} s (acknowledgements come with the periodic '
                     'heartbeat of the middleware)')
        return self.acknowledged
