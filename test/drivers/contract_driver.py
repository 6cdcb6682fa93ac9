"""
A stand-alone amplifier driver written from docs/CONTRACT.md and docs/DRIVER.md, not from our
bench, paced to the wall clock, publishing voltage, current and truth blocks. Its plant is an
ideal source behind a first-order lag (tau 0.5 ms) into a 1 nF / 100 Mohm load, or with
``--plant tube`` a stand-in tubular actuator that is none of our models, on a 2 kHz amplifier:
its displacement lags k V^2 (tau 0.2 s, 0.64 mm at 2 kV), its capacitance grows with it (600 pF
+ 6 % per mm plus a quadratic term), its "laser" reports the displacement. Rated 1500 V at the
terminal (``--rated``), the probe included: commands clipped at the rating less the probe
amplitude; a 50 ms watchdog to 0 V (``--watchdog``); the first node heard is the commander;
a probing sine with ``--probe HZ:VOLTS``; one block at 0 V on SIGINT / SIGTERM. ``--break NAME``
breaks one obligation, for de_conform's tests.

    python3 contract_driver.py --namespace /drv1 --probe 32:100 [--break no_watchdog]
    python3 contract_driver.py --namespace /drv2 --probe 32:100 --plant tube --rated 2100
"""

import argparse
import math
import signal
import time

from de_node_common.publisher_tagged_reader import PublisherTaggedReader
from de_interfaces.msg import ActuatorCommand, BenchTruth, SampleBlock
import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions

BREAKS = ('no_watchdog', 'index_gaps', 'unpaired_stamps', 'no_clip', 'any_commander', 'no_probe')
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
FS, N, TAU, C, R = 1024.0, 32, 0.5e-3, 1e-9, 1e8
# The stand-in tube: z' = (K V^2 - z) / TAU_Z; C(z) = C0 (1 + A z + B z^2); laser noise 1 um.
K, TAU_Z, C0, A, B, LENGTH, BANDWIDTH = 1.6e-10, 0.2, 600e-12, 60.0, 2.0e4, 0.110, 2e3


class Driver(Node):
    def __init__(self, namespace, probe, broken, plant='rc', rated=1500.0, watchdog=0.05):
        super().__init__('contract_driver', namespace=namespace)
        self.probe, self.broken = probe, broken
        self.plant, self.rated, self.watchdog, self.z = plant, rated, watchdog, 0.0
        self.pub_v = self.create_publisher(SampleBlock, 'voltage', QOS)
        self.pub_i = self.create_publisher(SampleBlock, 'current', QOS)
        self.pub_t = self.create_publisher(BenchTruth, 'truth', QOS)
        self.reader = PublisherTaggedReader(self, 'command', ActuatorCommand)
        self.create_subscription(ActuatorCommand, 'command', self.on_doorbell, QOS, raw=True)
        self.command, self.v, self.index, self.block = 0.0, 0.0, 0, 0
        self.commander, self.heard = None, time.monotonic()
        self.start_ns, self.start = time.time_ns(), time.monotonic()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(N / FS, self.on_tick, clock=steady)

    def sender(self, gid):
        """The node that publishes with ``gid``; None while the graph cannot name it."""
        for info in self.get_publishers_info_by_topic(self.resolve_topic_name('command')):
            if bytes(info.endpoint_gid[:16]) == gid and 'UNKNOWN' not in info.node_name:
                return info.node_namespace.rstrip('/') + '/' + info.node_name
        return None

    def on_doorbell(self, _raw):
        for gid, raw in self.reader.take():
            name = self.sender(gid)
            if 'any_commander' not in self.broken:
                if name is None:
                    continue  # not named yet: its next command will be
                self.commander = self.commander or name
                if name != self.commander:
                    continue
            voltage = deserialize_message(raw, ActuatorCommand).voltage
            if 'no_clip' not in self.broken:
                room = self.rated - (self.probe[1] if self.probe else 0.0)
                voltage = max(-room, min(room, voltage))
            self.command, self.heard = voltage, time.monotonic()

    def on_tick(self):
        due = int((time.monotonic() - self.start) * FS / N) + 1
        while self.block < min(due, self.block + 5):
            stale = time.monotonic() - self.heard > self.watchdog
            self.publish_block(0.0 if stale and 'no_watchdog' not in self.broken
                               else self.command)

    def publish_block(self, command):
        if 'index_gaps' in self.broken and self.block % 8 == 7:
            self.index += N  # a block of samples never published
        first, self.block = self.index, self.block + 1
        k = first + np.arange(N)
        source = np.full(N, command)
        if self.probe and 'no_probe' not in self.broken:
            source += self.probe[1] * np.sin(2 * math.pi * self.probe[0] * k / FS)
        decay, v = math.exp(-1 / (FS * TAU)), np.empty(N)
        if self.plant == 'tube':
            v, i, z, cap = self.tube_block(command, k)
        else:
            for j in range(N):
                self.v = source[j] + (self.v - source[j]) * decay
                v[j] = self.v
            i = C * np.gradient(v) * FS + v / R
            z, cap = math.nan, C
        v += np.random.normal(0.0, 0.05, N)
        stamp = self.start_ns + round(first * 1e9 / FS)
        for pub, data, shift in ((self.pub_v, v, 0), (self.pub_i, i, 3_000_000)):
            msg = SampleBlock(first_index=first, sample_rate=FS, data=data.tolist())
            if pub is self.pub_i and 'unpaired_stamps' in self.broken:
                stamp += shift
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
            pub.publish(msg)
        truth = BenchTruth(last_index=first + N - 1, capacitance=cap, charge=cap * self.v,
                           energy=0.5 * cap * self.v**2, voltage_p=self.v, displacement=z,
                           strain=z / LENGTH, force=math.nan)
        truth.header.stamp.sec, truth.header.stamp.nanosec = divmod(
            self.start_ns + round((first + N - 1) * 1e9 / FS), 10**9)
        self.pub_t.publish(truth)
        self.index = first + N

    def tube_block(self, command, k):
        """One block of the stand-in tube at sample indices ``k``: terminal voltage, current,
        laser, capacitance. Its amplifier (2 kHz) has settled at each sample instant: the
        held command, plus the probe through a first-order lag."""
        v, i = np.empty(N), np.empty(N)
        hz, volts = self.probe if self.probe and 'no_probe' not in self.broken else (0.0, 0.0)
        w = 2 * math.pi * hz
        gain = volts / complex(1.0, hz / BANDWIDTH)
        for j in range(N):
            p = gain * complex(math.cos(w * k[j] / FS), math.sin(w * k[j] / FS))
            v[j], dv = command + p.imag, w * p.real  # the probe and its time derivative
            dz = (K * v[j]**2 - self.z) / TAU_Z
            cap = C0 * (1.0 + A * self.z + B * self.z**2)
            i[j] = cap * dv + v[j] * C0 * (A + 2.0 * B * self.z) * dz + v[j] / R
            self.z += dz / FS
        self.v = v[-1]
        i += np.random.normal(0.0, 5e-9, N)
        laser = self.z + np.random.normal(0.0, 1e-6)
        return v, i, laser, C0 * (1.0 + A * self.z + B * self.z**2)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--namespace', default='/')
    parser.add_argument('--probe', help='HZ:VOLTS')
    parser.add_argument('--break', dest='broken', action='append', default=[], choices=BREAKS)
    parser.add_argument('--plant', choices=('rc', 'tube'), default='rc')
    parser.add_argument('--rated', type=float, default=1500.0, help='rated terminal voltage, V, the probe included')
    parser.add_argument('--watchdog', type=float, default=0.05,
                        help='0 V after this long without a command, s')
    args = parser.parse_args()
    probe = tuple(float(x) for x in args.probe.split(':')) if args.probe else None
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    driver = Driver(args.namespace, probe, set(args.broken), args.plant, args.rated,
                    args.watchdog)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    while not stop:
        rclpy.spin_once(driver, timeout_sec=0.01)
    driver.publish_block(0.0)  # the safe command on shutdown, and its block
    time.sleep(0.2)  # let the last block go out before the publishers leave
    driver.reader.close()
    driver.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
