"""
The message type of each topic of the contract (docs/CONTRACT.md), in the contract's order.
"""

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import CapacitanceEstimate
from de_interfaces.msg import SampleBlock
from de_interfaces.msg import Setpoint
from de_interfaces.msg import StrainEstimate
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64

from de_node_common import topics

TOPIC_TYPES = {
    topics.VOLTAGE: SampleBlock,
    topics.CURRENT: SampleBlock,
    topics.CAPACITANCE: CapacitanceEstimate,
    topics.STRAIN: StrainEstimate,
    topics.SETPOINT: Setpoint,
    topics.COMMAND: ActuatorCommand,
    topics.TRUTH: BenchTruth,
    topics.LOAD: Float64,
    topics.CLOCK: Clock,
}
