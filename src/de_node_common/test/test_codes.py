"""The runtime's code values are the message constants."""

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import Setpoint

from de_node_common import codes


def test_command_modes_are_the_message_constants():
    assert codes.MODE_VOLTAGE == ActuatorCommand.VOLTAGE
    assert codes.MODE_POWER == ActuatorCommand.POWER


def test_setpoint_quantities_are_the_message_constants():
    assert [codes.QUANTITY_DISPLACEMENT, codes.QUANTITY_STRAIN, codes.QUANTITY_VOLTAGE,
            codes.QUANTITY_FORCE, codes.QUANTITY_ENERGY] == [
        Setpoint.DISPLACEMENT, Setpoint.STRAIN, Setpoint.VOLTAGE, Setpoint.FORCE, Setpoint.ENERGY]


def test_every_contract_topic_has_its_type():
    from de_node_common.contract import TOPIC_TYPES
    from de_node_common.topics import CONTRACT

    assert tuple(TOPIC_TYPES) == CONTRACT
    assert TOPIC_TYPES['voltage'] is TOPIC_TYPES['current']
