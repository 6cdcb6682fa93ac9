"""
A controller's ``command`` output, and the safe command it leaves in force when it stops.

A bench holds the newest command until another one comes (zero-order hold), and a real
amplifier driver may keep holding it until its own watchdog acts, if it has one: a driver
written from docs/CONTRACT.md held 1416 V for about four minutes after its controller was
stopped with Ctrl-C, because the controller sent nothing on its way out. So a controller that
stops commands the safe output first (:meth:`CommandOutput.command_safe_output`), and sends
nothing after it.

The safe command is ``ActuatorCommand`` mode VOLTAGE, 0 V, whatever mode the controller ran
in. On the tube's HVA and the RC reference's ideal source that is 0 V at the terminal (the
HVA slews there within its current limit, 2 kV in about 1.2 ms); on the stack's flyback,
VOLTAGE is the converter's hysteresis voltage control, which discharges C_p to 0 V, as the
bench's own watchdog does (docs/SAFETY.md). A POWER discharge would do on the flyback only
(the tube's model refuses POWER block after block); VOLTAGE 0 V is a command every bench
takes.

Its ``last_index`` is :data:`SAFE_LAST_INDEX`, 2^63 - 1, because of how a bench reads
``last_index`` (``bench_node.py``, docs/SAFETY.md):

- the ``last_index`` the controller answered last names a block that is answered already: the
  bench drops such a command as a duplicate, so the 0 V would never apply;
- the last index of the next block would, in lockstep, answer a block the controller has not
  computed, and advance the bench on it;
- an index that ends no block needs the block size, which a controller that reads estimates
  does not know, and with one-sample blocks (a stack run of the benchmark) every index ends
  one.

An index beyond every block the bench has published answers no block: the bench takes it
at once, as it takes any such command, in lockstep and in real time, and neither counts it
as an answer nor steps the lockstep on it. A stream reaches 2^63 - 1 after 1.5e7 years at
20 kHz, so no published block ends there; it is the largest ``int64`` rather than the largest
``uint64`` so that a bag holding it still reads into the int64 index arrays of the analyses
(2^64 - 1 overflows them). The stamp is that of the last input the controller accepted (the
stream's time, as the watchdogs' commands), or 0 before any.

A controller that has published no command has nothing to make safe and publishes nothing:
a bench started alone takes the first node it hears as its commander, and a controller that
only says 0 V on its way out must not become that.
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
    """
    The ``command`` publisher of a controller node, which sends nothing once it has stopped.

    :param node: the controller.
    """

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
        Send the safe command (module docstring) once and stop this output.

        Waits up to ``ack_timeout`` for every matched subscriber (the bench) to acknowledge
        it and logs one INFO line, a WARNING when nothing subscribes. Idempotent: a second
        call sends nothing and returns the first answer.

        The command goes out at once and a bench in another process applies it from its next
        block; the acknowledgement is slower: Fast DDS acknowledges a lone sample when its
        writer's periodic heartbeat (3 s) asks for it, so across processes 0.5 s confirms it
        about one time in six. False is "not confirmed yet", not "lost".

        :param reason: why the controller stops (``SIGINT``, ``the end of the run``), logged.
        :param stamp_ns: the stamp of the last accepted input, ns (None: 0).
        :returns: True when every subscriber acknowledged the 0 V, or when this output never
            sent a command (nothing to make safe); False when nobody or not everybody
            acknowledged it within ``ack_timeout``.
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
