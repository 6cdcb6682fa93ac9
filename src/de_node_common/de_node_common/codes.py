"""
The code values of ``ActuatorCommand.mode`` and ``Setpoint.quantity`` (no rclpy here).

The ``.msg`` constants hold the same numbers (``test_codes`` checks them); these are for the
ROS-free cores (the bench models, the controllers), which do not import message classes.
"""

# ActuatorCommand.mode
MODE_VOLTAGE = 0  # a voltage-controlled stage: HVA, or flyback with hysteresis voltage control
MODE_POWER = 1  # the flyback converter driven directly: charge / off / discharge

# Setpoint.quantity and the unit of Setpoint.value
QUANTITY_DISPLACEMENT = 0  # m
QUANTITY_STRAIN = 1  # 1
QUANTITY_VOLTAGE = 2  # V
QUANTITY_FORCE = 3  # N
QUANTITY_ENERGY = 4  # J

# ActuatorCommand.last_index of a stopping controller's safe command: beyond every block, so it
# answers none (de_node_common.safe_output says why this number)
SAFE_LAST_INDEX = 2**63 - 1
