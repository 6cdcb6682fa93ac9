"""
de_setpoint refuses without sending. (One setpoint sent to a subscriber in the given namespace,
its value, quantity and ``--at`` stamp: test/test_setpoint_delivery.py, with delivery to every
subscriber; to a real-time rig, stamped at its send: test/test_setpoint_realtime.py.)
"""

import os
from pathlib import Path
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros
TOOL = Path(__file__).resolve().parents[3] / 'install/de_bringup/lib/de_bringup/de_setpoint'


@pytest.mark.parametrize('args, match', [
    (['nan'], 'not finite'),
    (['1.0', '--at', '-2'], '--at must be'),
    (['1.0', '--at', '2147483648'], '--at must be a time of 0 .. 2147483647 s'),  # int32 sec
    (['1.0', '--at', '1e300'], '--at must be a time of 0 .. 2147483647 s'),
    (['1.0', '--in', '-1'], '--in must be 0 .. 2147483647 s after now'),
    (['1.0', '--in', 'inf'], '--in must be'),
    (['1.0', '--wait', '0.2', '--namespace', '/nobody_here'], 'nobody subscribes'),
])
def test_refuses_without_sending(args, match):
    proc = subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          timeout=60, env=os.environ.copy())
    assert proc.returncode == 1
    assert match in proc.stderr and 'Traceback' not in proc.stderr


def test_at_and_in_together_are_refused():
    proc = subprocess.run([sys.executable, str(TOOL), '1.0', '--at', '5', '--in', '1'],
                          capture_output=True, text=True, timeout=60, env=os.environ.copy())
    assert proc.returncode == 2  # argparse's usage error
    assert 'not allowed with argument' in proc.stderr and 'Traceback' not in proc.stderr


def test_a_subscriber_that_left_before_confirming_is_named_not_lost():
    # The run ended while the tool waited: the graph is empty at the end. The recorder had
    # acknowledged before it left (received); the controller left first (named, with why).
    from de_bringup.tools.setpoint_delivery import Delivery
    from de_bringup.tools.setpoint_delivery import Subscriber

    recorder = Subscriber('/recorder', b'r', reliable=True, durable=True, compatible=True)
    controller = Subscriber('/pi_controller', b'c', reliable=True, durable=True,
                            compatible=True)
    delivery = Delivery()
    delivery.judge([recorder], {b'r', b'c'}, matched=True, acked=True)
    delivery.left({b'r': recorder, b'c': controller}, [])
    assert delivery.received == {'/recorder'}
    assert delivery.unconfirmed == {'/pi_controller': 'left the graph before it acknowledged'}


def test_a_subscriber_the_graph_has_not_named_yet_is_counted_not_printed_raw():
    from de_bringup.tools.setpoint_delivery import listing

    names = {'/a/recorder', '/_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_#01',
             '/_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_#02', '/a/pi_controller'}
    assert listing(names) == ('/a/pi_controller, /a/recorder, '
                              '2 node(s) not named in the graph yet')


def test_a_refusal_is_judged_from_the_receivers_reports():
    from de_bringup.tools.setpoint_delivery import REFUSED
    from de_bringup.tools.setpoint_delivery import Refusals

    refusals = Refusals()
    # before the send: each receiver's count so far (an earlier setpoint it refused included)
    refusals.heard('/a/pi_controller', {REFUSED: 2}, f'{REFUSED}: an earlier one')
    refusals.heard('/a/recorder', {}, 'ok')
    refusals.sent = True
    refusals.heard('/a/pi_controller', {REFUSED: 2}, 'ok')  # not this one
    refusals.heard('/a/recorder', {'write_stopped': 0}, 'ok')
    assert refusals.refused == {}
    refusals.heard('/a/pi_controller', {REFUSED: 3}, f'{REFUSED}: 0.05 m is outside the range')
    # first heard after the send: its message says whether it refused since its last report
    refusals.heard('/a/late_one', {REFUSED: 4}, 'ok')
    refusals.heard('/a/late_two', {REFUSED: 1}, f'{REFUSED}: not a quantity it tracks')
    assert refusals.refused == {'/a/pi_controller': '0.05 m is outside the range',
                                '/a/late_two': 'not a quantity it tracks'}


def test_a_refusal_whose_own_report_was_missed_is_named_by_the_last_reason():
    from de_bringup.tools.setpoint_delivery import REFUSED
    from de_bringup.tools.setpoint_delivery import Refusals

    refusals = Refusals()
    refusals.heard('/a/pi_controller', {REFUSED: 0}, 'ok')
    refusals.sent = True
    # the WARN report of the refusal went by before this reader's subscription matched; the
    # next, OK, report still carries the count and the reason
    refusals.heard('/a/pi_controller', {REFUSED: 1}, 'ok',
                   f'{REFUSED}: value 0.05 is outside the accepted range [0, 0.01]')
    assert refusals.refused == {
        '/a/pi_controller': 'value 0.05 is outside the accepted range [0, 0.01]'}
