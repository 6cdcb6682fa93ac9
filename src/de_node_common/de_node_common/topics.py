"""
The topic names of the contract (docs/CONTRACT.md), relative so that a namespace
(``--ros-args -r __ns:=/act1``) runs a second actuator.
"""

VOLTAGE = 'voltage'  # SampleBlock, V: bench -> estimator
CURRENT = 'current'  # SampleBlock, A: bench -> estimator
CAPACITANCE = 'capacitance'  # CapacitanceEstimate: estimator -> anyone
STRAIN = 'strain'  # StrainEstimate: estimator -> controller
SETPOINT = 'setpoint'  # Setpoint: setpoint source -> controller
COMMAND = 'command'  # ActuatorCommand: controller -> bench
TRUTH = 'truth'  # BenchTruth: bench -> recorder, analysis, sensor-based baselines
LOAD = 'load'  # std_msgs/Float64, N: anyone -> bench
CLOCK = '/clock'  # rosgraph_msgs/Clock: the lockstep bench -> all

CONTRACT = (VOLTAGE, CURRENT, CAPACITANCE, STRAIN, SETPOINT, COMMAND, TRUTH, LOAD, CLOCK)
