"""SetpointQueue: setpoints apply from their stamp; bad ones are refused and counted."""

import math

import pytest

from de_controllers.setpoint_queue import SetpointQueue

DISPLACEMENT, ENERGY = 0, 4


def test_newest_setpoint_not_later_than_the_time_applies():
    q = SetpointQueue({DISPLACEMENT: (0.0, 1e-3)})
    assert q.push(DISPLACEMENT, 0.3e-3, 1_000) is None
    assert q.push(DISPLACEMENT, 0.5e-3, 2_000) is None
    assert q.at(500) is None  # nothing in force yet
    assert q.at(1_000).value == 0.3e-3
    assert q.at(1_999).value == 0.3e-3
    assert q.at(5_000).value == 0.5e-3 and q.pending == 0
    # a late "from now on" setpoint (stamp in the past) applies at once
    assert q.push(DISPLACEMENT, 0.4e-3, 0) is None
    assert q.at(5_001).value == 0.4e-3


@pytest.mark.parametrize('quantity, value, stamp, match', [
    (DISPLACEMENT, math.nan, 0, 'not finite'),
    (DISPLACEMENT, math.inf, 0, 'not finite'),
    (DISPLACEMENT, 2e-3, 0, 'outside the accepted range'),
    (DISPLACEMENT, -1e-3, 0, 'outside the accepted range'),
    (ENERGY, 1e-3, 0, 'not supported'),
    (DISPLACEMENT, 0.3e-3, 10**18, 'ahead of the controller'),
])
def test_refused_setpoints_change_nothing(quantity, value, stamp, match):
    q = SetpointQueue({DISPLACEMENT: (0.0, 1e-3)})
    q.push(DISPLACEMENT, 0.3e-3, 0)
    assert q.at(10).value == 0.3e-3
    assert match in q.push(quantity, value, stamp)
    assert q.rejected == 1 and q.at(20).value == 0.3e-3 and q.pending == 0


def test_before_the_first_answer_any_stamp_is_accepted():
    q = SetpointQueue({DISPLACEMENT: (0.0, 1e-3)})
    system_time = 1_797_000_000 * 10**9  # a real-time rig stamps with system time
    assert q.push(DISPLACEMENT, 0.3e-3, system_time) is None
    assert q.at(system_time + 1).value == 0.3e-3
