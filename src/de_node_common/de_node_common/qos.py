"""
QoS profiles by role. Lockstep needs every data hop reliable; setpoints are latched
(transient-local) for late joiners; recording and streaming keep deep queues.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

# Measurement, estimate, command and load topics: lockstep needs every hop reliable.
DATA_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

# An estimator's subscriptions to the sample blocks: reliable, and deep enough that a momentary
# stall of the estimator's process (a few hundred ms) loses no block of a burst (a replay at
# twice the recorded rate, a real-time bench during a GC pause): a lost block is a lost charge
# integral for the EKF and a lost window for the FFT. Readers only; writers keep DATA_QOS.
SAMPLE_INPUT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

# /clock: reliable, deep enough for a fast lockstep bench.
CLOCK_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)

# setpoint: reliable and transient-local, so a controller or recorder that connects late still
# gets the setpoints published before it (up to SETPOINT_DEPTH of them).
SETPOINT_DEPTH = 100
SETPOINT_QOS = QoSProfile(depth=SETPOINT_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)

# A recorder's or a per-sample stream's subscriptions: reliable, deep (a burst of blocks).
RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
SETPOINT_RECORD_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)

# /diagnostics: as diagnostic_updater publishes it (reliable, volatile): every reader matches,
# and a reader matches every writer (a lab's driver's too). Nothing is latched: a late joiner
# hears each node at its next report, within the report period (1 s: every node reports every
# period, changed or not), so whatever it hears is fresh.
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
