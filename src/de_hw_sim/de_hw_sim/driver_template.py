"""
A driver to copy: the five methods the ``bench`` node needs from a lab's hardware.

Replace the bodies marked HARDWARE with your amplifier's and DAQ's calls (docs/DRIVER.md). As
shipped, a loopback: an amplifier with a first-order lag ``tau`` into a series R-C, sampled at
the sample instants; ``paced`` makes :meth:`read_block` wait for the wall clock, as a DAQ does.
"""

import math
import time

import numpy as np

from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import Truth


class LoopbackDriver:
    transducer = 'loopback'
    unmeasured = ('displacement', 'strain', 'force', 'energy', 'voltage_p')  # no laser, no cell

    def __init__(self, sample_rate, block_size, rated_voltage=1000.0, capacitance=2.0e-9,
                 resistance=5.0e4, tau=2.0e-4, paced=False):
        self.sample_rate, self.rated_voltage, self.paced = sample_rate, rated_voltage, paced
        self._c, self._rc, self._tau = capacitance, resistance * capacitance, tau
        self._setpoint = 0.0  # V, what the amplifier is told
        self._v_amp = self._v_c = 0.0  # V, amplifier output and capacitor voltage
        self._next_read = None  # s, monotonic time the next block's last sample exists

    def open(self):  # HARDWARE: connect, arm the DAQ, output 0 V
        self._next_read = None  # the clock starts with the first read

    def write(self, command: Command):  # HARDWARE: set the amplifier's analogue input
        self._setpoint = command.voltage

    def read_block(self, n):  # HARDWARE: one blocking DAQ read of n voltage/current samples
        if self.paced:
            self._next_read = (self._next_read or time.monotonic()) + n / self.sample_rate
            time.sleep(max(0.0, self._next_read - time.monotonic()))
        dt = 1.0 / self.sample_rate
        a_amp, a_c = math.exp(-dt / self._tau), math.exp(-dt / self._rc)
        v, i = np.empty(n), np.empty(n)
        for k in range(n):  # the sample sees the state at its instant, then time moves on
            v[k] = self._v_amp
            i[k] = (self._v_amp - self._v_c) * self._c / self._rc
            self._v_c = self._v_amp + (self._v_c - self._v_amp) * a_c
            self._v_amp = self._setpoint + (self._v_amp - self._setpoint) * a_amp
        truth = Truth(capacitance=self._c, charge=self._c * self._v_c)
        return BlockOutput(voltage=v, current=i, truth=truth)

    def safe(self):  # HARDWARE: 0 V at the amplifier now (and open a dump relay if you have one)
        self._setpoint = 0.0

    def close(self):  # HARDWARE: disarm, disconnect
        self._next_read = None
