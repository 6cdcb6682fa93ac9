"""
The ``setpoint_waveform`` node: a waveform published as time-stamped setpoints, ahead of time.

The waveform on the grid ``t_j = start_time + j period`` up to ``lead`` beyond the latest
``/clock`` (or the node's clock with ``clock: system``); a repeated value is not published
again; transient-local, so a late subscriber gets the first batch.
"""

from __future__ import annotations

import sys

from de_interfaces.msg import Setpoint
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from de_controllers.waveforms import make_waveform
from de_controllers.waveforms import MultiSine
from de_controllers.waveforms import PeriodicWaveform
from de_controllers.waveforms import SHAPES
from de_controllers.waveforms import Sweep
from de_controllers.waveforms import WaveformError
from de_node_common import codes
from de_node_common import topics
from de_node_common.node_main import run_node
from de_node_common.params import check_choice
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import NodeParameterError
from de_node_common.params import text_param
from de_node_common.qos import CLOCK_QOS
from de_node_common.qos import SETPOINT_DEPTH
from de_node_common.qos import SETPOINT_QOS
from de_node_common.stamps import clock_ns
from de_node_common.stamps import set_stamp

_BIG = 1.0e12
# The defaults of the shapes' parameters: the tube paper's references (waveforms.py)
_PERIODIC = PeriodicWaveform()  # tube Table III: 0.2-0.6 mm at 0.05 Hz
_EQ12 = MultiSine()  # tube Eq. 12
_SWEEP = Sweep()


class SetpointWaveformNode(Node):
    """Publishes ``setpoint`` from a waveform, ``lead`` seconds ahead of the clock."""

    def __init__(self, **kwargs) -> None:
        super().__init__('setpoint_waveform', **kwargs)
        self._declare()
        g = {name: self.get_parameter(name).value for name in self._names}
        check_choice('shape', g['shape'], SHAPES)
        check_choice('clock', g['clock'], ('sim', 'system'))
        check_choice('sweep_method', g['sweep_method'], ('linear', 'logarithmic'))
        if g['lead'] > (SETPOINT_DEPTH - 10) * g['period']:
            msg = (f'parameter lead {g["lead"]:g} s must be <= {SETPOINT_DEPTH - 10} periods '
                   f'({(SETPOINT_DEPTH - 10) * g["period"]:g} s): the transient-local history '
                   f'holds {SETPOINT_DEPTH} setpoints')
            raise NodeParameterError(msg)
        try:
            self._waveform = make_waveform(g['shape'], g)
        except (WaveformError, KeyError, TypeError) as err:
            raise NodeParameterError(f'waveform {g["shape"]!r}: {err}') from None
        self._quantity = g['quantity']
        self._period_ns = round(g['period'] * 1e9)
        self._start_ns = round(g['start_time'] * 1e9)
        self._lead_ns = round(g['lead'] * 1e9)
        self._next = 0  # next grid index to publish
        self._last_value: float | None = None
        self.published = 0
        self._pub = self.create_publisher(Setpoint, topics.SETPOINT, SETPOINT_QOS)
        # one message, refilled for every publish (publish serialises it at once)
        self._msg = Setpoint(quantity=self._quantity)
        if g['clock'] == 'sim':
            self.create_subscription(ClockMsg, topics.CLOCK, self._on_clock, CLOCK_QOS,
                                     raw=True)
            self._publish_until(0)
        else:
            self.create_timer(g['period'], self._on_timer)
        self.get_logger().info(
            f'{g["shape"]} setpoint (quantity {self._quantity}) every {g["period"]:g} s, '
            f'{g["lead"]:g} s ahead of the {g["clock"]} clock')

    _names = ('quantity', 'shape', 'minimum', 'maximum', 'frequency', 'phase', 'amplitudes',
              'frequencies', 'phases', 'offset', 'amplitude', 'sweep_start', 'sweep_end',
              'sweep_duration', 'sweep_method', 'step_times', 'step_values', 'initial', 'value',
              'period', 'lead', 'start_time', 'clock')

    def _declare(self) -> None:
        d = self.declare_parameter
        d('quantity', 0, int_param(
            'what the setpoint is: 0 DISPLACEMENT (m), 1 STRAIN (1), 2 VOLTAGE (V), 3 FORCE (N), '
            '4 ENERGY (J)', codes.QUANTITY_DISPLACEMENT, codes.QUANTITY_ENERGY))
        d('shape', 'sine', text_param(f'waveform: {", ".join(SHAPES)}'))
        d('minimum', _PERIODIC.minimum, float_param(
            'lowest value (periodic shapes), setpoint unit', -_BIG, _BIG))
        d('maximum', _PERIODIC.maximum, float_param(
            'highest value (periodic shapes), setpoint unit', -_BIG, _BIG))
        d('frequency', _PERIODIC.frequency, float_param(
            'frequency of the periodic shapes, Hz', 1e-9, 1e6))
        d('phase', _PERIODIC.phase, float_param(
            'phase, periods in [0, 1); 0: minimum at t = 0', 0.0, 0.999999))
        d('amplitudes', list(_EQ12.amplitudes), text_param(
            'multisine amplitudes, setpoint unit (default: tube Eq. 12 in m)'))
        d('frequencies', list(_EQ12.frequencies), text_param(
            'multisine frequencies, Hz (tube Eq. 12)'))
        d('phases', list(_EQ12.phases), text_param('multisine phases, rad (tube Eq. 12)'))
        d('offset', _EQ12.offset, float_param(
            'multisine / sweep offset, setpoint unit (tube Eq. 12)', -_BIG, _BIG))
        d('amplitude', _SWEEP.amplitude, float_param('sweep amplitude, setpoint unit',
                                                     0.0, _BIG))
        d('sweep_start', _SWEEP.start_frequency, float_param('sweep start frequency, Hz',
                                                             1e-9, 1e6))
        d('sweep_end', _SWEEP.end_frequency, float_param('sweep end frequency, Hz', 1e-9, 1e6))
        d('sweep_duration', _SWEEP.duration, float_param('sweep duration, s', 1e-9, 1e9))
        d('sweep_method', _SWEEP.method, text_param('sweep progression: linear, logarithmic'))
        d('step_times', [0.0], text_param('step list times, s (strictly increasing)'))
        d('step_values', [0.0], text_param('step list values, setpoint unit'))
        d('initial', 0.0, float_param('step list value before the first step', -_BIG, _BIG))
        d('value', 0.0, float_param('constant value, setpoint unit', -_BIG, _BIG))
        d('period', 1.0 / 32.0, float_param(
            'setpoint grid, s; the bench block period (1/32 s = 32 samples at 1024 Hz; at least '
            '10 us: the shortest bench block, one sample at 20 kHz, is 50 us)', 1e-5, 3600.0))
        d('lead', 0.25, float_param('how far ahead of the clock setpoints are published, s',
                                    0.0, 3600.0))
        d('start_time', 0.0, float_param('sim time at which the waveform starts (its t = 0), s',
                                         0.0, 1e9))
        d('clock', 'sim', text_param('time source: sim (/clock) or system (wall timer)'))

    def _publish_until(self, now_ns: int) -> None:
        horizon = now_ns + self._lead_ns
        msg = self._msg
        while self._start_ns + self._next * self._period_ns <= horizon:
            t_ns = self._start_ns + self._next * self._period_ns
            value = float(self._waveform.value((t_ns - self._start_ns) * 1e-9))
            self._next += 1
            if value == self._last_value:
                continue
            self._last_value = value
            msg.value = value
            set_stamp(msg.header.stamp, t_ns)
            self._pub.publish(msg)
            self.published += 1

    def _on_clock(self, data: bytes) -> None:
        self._publish_until(clock_ns(data))

    def _on_timer(self) -> None:
        now = self.get_clock().now().nanoseconds
        if self._next == 0:
            # Real time: the waveform's t = 0 is the first tick unless a start_time is given.
            self._start_ns = max(self._start_ns, now)
        self._publish_until(now)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SetpointWaveformNode, args))
