"""
A controller stopped with SIGINT or SIGTERM leaves the bench at 0 V at once, not at its last
command until the bench's watchdog acts.

Real processes on the real middleware: the ``bench`` executable and the controller (and its
estimator) started from their installed executables, this process only listening. In real
time the bench's ``command_timeout`` is 5 s, so within the second after the signal only the
controller's own last command can have brought the terminal to 0 V. In lockstep the last
command (``last_index`` 2^63 - 1, de_node_common.safe_output) must be applied without
answering the block the bench waits for: no duplicate warning, the block simulated after the
lockstep timeout at 0 V, and a controller started afterwards runs the bench on. A controller
whose callback raises commands 0 V on its way out as well.

Run with ``-s`` to see the measured times from the signal to 0 V at the terminal.
"""

import os
import signal
import subprocess
import sys
import time

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import BenchTruth
from de_interfaces.msg import SampleBlock
import numpy as np
import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from de_node_common.qos import RECORD_QOS
from de_node_common.safe_output import SAFE_LAST_INDEX
from de_node_common.stamps import stamp_ns
from support.processes import executable
from support.processes import start
from support.processes import stop_all

pytestmark = pytest.mark.ros

WATCHDOG = 5.0  # s: the bench's command_timeout in real time, far beyond what is measured
SAFE_PHRASE = 'stopping: commanded 0 V (safe output) on'


class Rig:
    """Processes of one rig in one namespace, one log, and a probe of the bench's output."""

    def __init__(self, ros_context, namespace, tmp_path):
        self.namespace = namespace
        self.log_path = tmp_path / 'rig.log'
        self.log = open(self.log_path, 'w+')
        self.procs = {}
        self.node = Node('probe', context=ros_context, namespace=namespace)
        self.blocks = []  # (arrival wall ns, voltage block)
        self.truth = []
        self.node.create_subscription(
            SampleBlock, 'voltage', lambda m: self.blocks.append((time.time_ns(), m)), RECORD_QOS)
        self.node.create_subscription(BenchTruth, 'truth', self.truth.append, RECORD_QOS)
        self.executor = SingleThreadedExecutor(context=ros_context)
        self.executor.add_node(self.node)

    def start(self, name, package, executable_name, *params):
        self.procs[name] = start(package, executable_name, self.namespace, self.log, *params)
        return self.procs[name]

    def text(self):
        return self.log_path.read_text()

    def spin_until(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            for name, proc in self.procs.items():
                assert name == 'stopped' or proc.poll() is None, (
                    f'{name} exited ({proc.returncode}):\n{self.text()[-3000:]}')
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def wait_for_log(self, phrase, timeout=30.0):
        assert self.spin_until(lambda: phrase in self.text(), timeout), self.text()[-3000:]

    def close(self):
        stop_all(self.procs.values())
        self.executor.shutdown()
        self.node.destroy_node()
        self.log.close()


@pytest.fixture
def rig(ros_context, namespace, tmp_path):
    r = Rig(ros_context, namespace, tmp_path)
    try:
        yield r
    finally:
        r.close()


def block_mean(block):
    return float(np.mean(block.data))


def steady_at(rig, volts, tolerance, period_ns):
    """The newest block is at ``volts`` (block mean) and within three blocks of the wall clock."""
    def check():
        if len(rig.blocks) < 8:
            return False
        _, block = rig.blocks[-1]
        return (abs(block_mean(block) - volts) < tolerance
                and time.time_ns() - stamp_ns(block.header.stamp) < 3 * period_ns)
    return check


def time_to_zero(rig, t_signal_ns, threshold):
    """
    From the signal to the first block at 0 V (|block mean| < threshold) that starts after
    it, and every later block as low: (by the bench's sample clock, by its arrival here), s.
    """
    after = [(arrived, b) for arrived, b in rig.blocks if stamp_ns(b.header.stamp) >= t_signal_ns]
    low = [abs(block_mean(b)) < threshold for _, b in after]
    assert True in low, [round(block_mean(b), 1) for _, b in after[:20]]
    first = low.index(True)
    assert all(low[first:]), [round(block_mean(b), 1) for _, b in after[first:first + 20]]
    arrived, block = after[first]
    return (stamp_ns(block.header.stamp) - t_signal_ns) * 1e-9, (arrived - t_signal_ns) * 1e-9


def stop_and_time(rig, sig, period_ns, threshold, settle_blocks=16):
    """
    Signal the controller, wait for its exit and ``settle_blocks`` more blocks: the times of
    :func:`time_to_zero` and the controller's exit after the signal (within 10 ms), s.
    """
    controller = rig.procs.pop('controller')
    rig.procs['stopped'] = controller
    t_signal = time.time_ns()
    controller.send_signal(sig)
    assert rig.spin_until(lambda: controller.poll() is not None, 15.0), rig.text()[-3000:]
    exited = (time.time_ns() - t_signal) * 1e-9
    assert controller.returncode == 0, rig.text()[-3000:]
    end = t_signal + settle_blocks * period_ns
    assert rig.spin_until(lambda: stamp_ns(rig.blocks[-1][1].header.stamp) > end, 10.0)
    return (*time_to_zero(rig, t_signal, threshold), exited)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_stopped_constant_command_leaves_a_real_time_bench_at_0_v(rig, sig):
    period_ns = round(32 / 1024 * 1e9)
    rig.start('bench', 'de_hw_sim', 'bench', 'lockstep:=false', f'command_timeout:={WATCHDOG}')
    rig.start('controller', 'de_controllers', 'constant_command', 'voltage:=500.0')
    assert rig.spin_until(steady_at(rig, 500.0, 1.0, period_ns), 30.0), rig.text()[-3000:]
    by_samples, by_arrival, exited = stop_and_time(rig, sig, period_ns, threshold=1.0)
    name = signal.Signals(sig).name
    print(f'constant_command 500 V on rc/ideal, {name}: 0 V at the terminal '
          f'{by_samples * 1e3:.1f} ms after the signal (sample clock), seen here after '
          f'{by_arrival * 1e3:.1f} ms; the controller exited after {exited * 1e3:.0f} ms')
    # the ideal source is at 0 V from the block after the command's arrival: a few blocks,
    # far inside the bench's 5 s watchdog, which never fired
    assert by_samples < 1.0 and by_arrival < 1.0
    text = rig.text()
    assert f'{SAFE_PHRASE} {name}' in text, text[-3000:]
    assert 'no command for' not in text, text[-3000:]


def test_a_stopped_pi_controller_leaves_the_tube_at_0_v(rig, tube_calibration_file):
    # the tube's closed loop by the paper's scheme (FFT self-sensing, PI) in real time at
    # 0.4 mm (about 1 kV); only the controller is stopped, the estimator runs on
    period_ns = round(32 / 1024 * 1e9)
    rig.start('bench', 'de_hw_sim', 'bench', 'transducer:=tube', 'power_stage:=hva',
              'lockstep:=false', f'command_timeout:={WATCHDOG}')
    rig.procs['estimator'] = subprocess.Popen(
        [executable('de_self_sensing', 'fft_estimator'), '--ros-args', '-r',
         f'__ns:={rig.namespace}', '--params-file', str(tube_calibration_file)],
        stdout=rig.log, stderr=subprocess.STDOUT, env=os.environ.copy())
    rig.start('setpoint', 'de_controllers', 'setpoint_waveform', 'clock:=system',
              'shape:=constant', 'value:=0.4e-3')
    rig.start('controller', 'de_controllers', 'pi_controller', 'feedback:=estimate')

    def tracking():
        # the laser within 0.05 mm of 0.4 mm, the terminal well above the probe's 100 V
        return (len(rig.truth) > 64 and abs(rig.truth[-1].displacement - 0.4e-3) < 0.05e-3
                and len(rig.blocks) > 0 and block_mean(rig.blocks[-1][1]) > 500.0
                and time.time_ns() - stamp_ns(rig.blocks[-1][1].header.stamp) < 3 * period_ns)

    assert rig.spin_until(tracking, 60.0), rig.text()[-3000:]
    held = block_mean(rig.blocks[-1][1])
    # the block mean over one 32 Hz probe period is the HVA's output without the probe
    by_samples, by_arrival, exited = stop_and_time(rig, signal.SIGINT, period_ns, threshold=5.0)
    print(f'pi_controller at {held:.0f} V on tube/hva, SIGINT: 0 V at the terminal '
          f'{by_samples * 1e3:.1f} ms after the signal (sample clock), seen here after '
          f'{by_arrival * 1e3:.1f} ms; the controller exited after {exited * 1e3:.0f} ms')
    assert by_samples < 1.0 and by_arrival < 1.0
    text = rig.text()
    assert f'{SAFE_PHRASE} SIGINT' in text, text[-3000:]
    assert 'no command for' not in text, text[-3000:]


def test_a_stopped_power_mode_controller_leaves_the_stack_discharged(rig):
    # a controller in POWER mode (here constant_command charging the flyback) stops with a
    # VOLTAGE 0 V command: the converter's voltage control discharges C_p
    period_ns = round(200 / 20000.0 * 1e9)
    rig.start('bench', 'de_hw_sim', 'bench', 'transducer:=stack', 'power_stage:=flyback',
              'sample_rate:=20000.0', 'block_size:=200', 'lockstep:=false',
              f'command_timeout:={WATCHDOG}')
    rig.start('controller', 'de_controllers', 'constant_command', 'mode:=1', 'power:=1',
              'peak_current:=4.0')

    def charged():
        return (len(rig.truth) > 8 and rig.truth[-1].voltage_p > 1500.0
                and time.time_ns() - stamp_ns(rig.truth[-1].header.stamp) < 3 * period_ns)

    assert rig.spin_until(charged, 60.0), rig.text()[-3000:]
    held = rig.truth[-1].voltage_p
    by_samples, by_arrival, exited = stop_and_time(rig, signal.SIGINT, period_ns, threshold=30.0)
    print(f'constant_command POWER +1 on stack/flyback (v_p {held:.0f} V), SIGINT: 0 V at '
          f'the terminal {by_samples * 1e3:.1f} ms after the signal (sample clock), seen '
          f'here after {by_arrival * 1e3:.1f} ms; the controller exited after '
          f'{exited * 1e3:.0f} ms')
    assert by_samples < 1.0 and by_arrival < 1.0
    v_p = [m.voltage_p for m in rig.truth[-8:]]
    assert max(abs(v) for v in v_p) < 30.0, v_p
    text = rig.text()
    assert f'{SAFE_PHRASE} SIGINT' in text and 'no command for' not in text, text[-3000:]


def test_in_lockstep_the_last_command_applies_without_answering_a_block(rig):
    rig.start('bench', 'de_hw_sim', 'bench', 'lockstep_timeout:=1.0')
    rig.start('controller', 'de_controllers', 'constant_command', 'voltage:=500.0')
    assert rig.spin_until(lambda: len(rig.blocks) > 40
                          and abs(block_mean(rig.blocks[-1][1]) - 500.0) < 1.0, 30.0)
    controller = rig.procs.pop('controller')
    rig.procs['stopped'] = controller
    controller.send_signal(signal.SIGINT)
    assert rig.spin_until(lambda: controller.poll() is not None, 15.0), rig.text()[-3000:]
    assert controller.returncode == 0, rig.text()[-3000:]
    # the bench waited for the answer to the block it had published (the lockstep timeout),
    # then simulated the next block at 0 V: the last command applied, answering nothing. Had
    # it answered that block, the bench would have stepped at once, with no gap
    n = len(rig.blocks)
    assert rig.spin_until(lambda: len(rig.blocks) > n + 1, 10.0), rig.text()[-3000:]
    means = [block_mean(b) for _, b in rig.blocks]
    first = next((k for k in range(41, len(means)) if abs(means[k]) < 1.0), None)
    assert first is not None, f'the bench holds {means[-1]:g} V: the last command was dropped'
    assert all(abs(m) < 1.0 for m in means[first:]), means[first - 2:]
    assert all(abs(m - 500.0) < 1.0 for m in means[first - 20:first]), means[first - 20:]
    gap = (rig.blocks[first][0] - rig.blocks[first - 1][0]) * 1e-9
    assert gap > 0.9, gap  # lockstep_timeout 1 s
    # a controller of the same name started again runs the bench on, block by block
    rig.start('controller', 'de_controllers', 'constant_command', 'voltage:=200.0')
    assert rig.spin_until(lambda: abs(block_mean(rig.blocks[-1][1]) - 200.0) < 1.0
                          and len(rig.blocks) > n + 40, 30.0), rig.text()[-3000:]
    text = rig.text()
    assert f'{SAFE_PHRASE} SIGINT' in text, text[-3000:]
    assert 'dropped' not in text and 'duplicate' not in text, text[-3000:]
    firsts = [b.first_index for _, b in rig.blocks]
    assert firsts == list(range(firsts[0], firsts[0] + 32 * len(firsts), 32))  # none lost
    assert rig.procs['bench'].poll() is None


FAILING_CONTROLLER = '''
import sys
from de_interfaces.msg import ActuatorCommand
from rclpy.node import Node
from de_node_common.node_main import run_node
from de_node_common.safe_output import CommandOutput


class Failing(Node):
    """Commands 300 V ten times, then its callback raises."""

    def __init__(self, **kwargs):
        super().__init__('failing_controller', **kwargs)
        self._output = CommandOutput(self)
        self.sent = 0
        self.create_timer(0.05, self._tick)

    def _tick(self):
        if self.sent == 10:
            raise RuntimeError('a bug in a callback')
        if self._output.publisher.get_subscription_count():
            self._output.publish(ActuatorCommand(last_index=self.sent, voltage=300.0))
            self.sent += 1

    def command_safe_output(self, reason):
        return self._output.command_safe_output(reason)


sys.exit(run_node(Failing, sys.argv))
'''


def test_a_controller_whose_callback_raises_still_commands_0_v(rig):
    # run_node commands the safe output on the way out of an unhandled error too
    got = []
    rig.node.create_subscription(ActuatorCommand, 'command', got.append, RECORD_QOS)
    proc = subprocess.Popen([sys.executable, '-c', FAILING_CONTROLLER, '--ros-args', '-r',
                             f'__ns:={rig.namespace}'], stdout=rig.log, stderr=subprocess.STDOUT,
                            env=os.environ.copy())
    rig.procs['stopped'] = proc
    assert rig.spin_until(lambda: proc.poll() is not None and len(got) >= 11, 30.0), (
        got, rig.text()[-3000:])
    assert proc.returncode != 0  # the error is not hidden: a traceback, a failed exit
    assert [c.voltage for c in got] == [300.0] * 10 + [0.0]
    assert (got[-1].mode, got[-1].last_index) == (ActuatorCommand.VOLTAGE, SAFE_LAST_INDEX)
    text = rig.text()
    assert f'{SAFE_PHRASE} an unhandled RuntimeError' in text
    assert 'RuntimeError: a bug in a callback' in text, text[-3000:]
