"""
The stamp of a setpoint sent by hand, in the receivers' time base (no ROS graph here).

Lockstep: the newest /clock heard; real time (a silent /clock publisher, or none): the system
time, so that a real-time bag holds the setpoint at its send time and not at 0. ``--at`` is an
absolute time in that base, ``--in`` is relative to now; what a stamp cannot hold is refused.
The Fast DDS profile that lets a send be confirmed at once keeps the user's own profile.
"""

import xml.etree.ElementTree as ET

import pytest

from de_bringup.tools.fast_acks import NAMESPACE
from de_bringup.tools.fast_acks import profiles_with_fast_heartbeats
from de_bringup.tools.fast_acks import use_fast_heartbeats
from de_bringup.tools.setpoint_stamp import check_times
from de_bringup.tools.setpoint_stamp import ClockProbe
from de_bringup.tools.setpoint_stamp import describe
from de_bringup.tools.setpoint_stamp import past_note
from de_bringup.tools.setpoint_stamp import setpoint_stamp
from de_bringup.tools.setpoint_stamp import STAMP_MAX_S
from de_bringup.tools.setpoint_stamp import time_base

SYSTEM_NOW = 1_798_179_079_123_456_789  # ns, a system time of 2026


def test_a_clock_heard_means_sim_time_at_once():
    probe = ClockProbe()
    probe.publishers(1, now=10.0)
    assert probe.base(10.0) is None  # matched, nothing heard yet: listen on
    probe.heard(5_000_000_000)
    probe.heard(4_000_000_000)  # an older one arriving late does not move time back
    assert probe.base(10.001) == 'sim' and probe.newest_ns == 5_000_000_000


def test_no_clock_publisher_and_no_sample_means_system_time_once_the_graph_had_time():
    # the rig's publishers may be discovered a round after its subscribers: no /clock
    # publisher yet is no evidence until the silence has passed
    probe = ClockProbe()
    probe.publishers(0, now=1.0)
    assert probe.base(1.0) == 'no publisher'
    assert time_base([probe], 1.5, since=1.0, silence=2.0) == (None, None)
    assert time_base([probe], 3.0, since=1.0, silence=2.0) == ('system', None)


def test_a_silent_clock_publisher_is_a_real_time_bench():
    # the real-time bench keeps a /clock publisher and publishes nothing on it
    probe = ClockProbe(silence=0.2)
    probe.publishers(1, now=3.0)
    assert probe.base(3.1) is None
    probe.publishers(1, now=3.15)  # still matched: the silence counts from the first match
    assert probe.base(3.2) == 'system'


def test_the_rigs_own_clock_comes_before_the_absolute_one():
    own, absolute = ClockProbe(), ClockProbe()
    own.publishers(1, now=0.0)
    absolute.publishers(1, now=0.0)
    absolute.heard(500_000_000_000)  # another rig's /clock in the domain, far ahead
    assert time_base([own, absolute], 0.01) == (None, None)  # the rig's own may still come
    own.heard(2_000_000_000)
    assert time_base([own, absolute], 0.02) == ('sim', own)
    quiet = ClockProbe()  # no NS/clock publisher: /clock decides
    assert time_base([quiet, absolute], 0.02) == ('sim', absolute)
    assert time_base([absolute, own], 0.02) == ('sim', absolute)  # its precedence, if first
    silent = ClockProbe()  # a matched /clock publisher that stays silent: 2 s by default
    silent.publishers(1, now=0.0)
    assert time_base([silent, ClockProbe()], 1.5) == (None, None)
    assert time_base([silent, ClockProbe()], 2.0) == ('system', None)  # a real-time bench


@pytest.mark.parametrize('now, at, after, want', [
    (SYSTEM_NOW, None, None, SYSTEM_NOW),                       # now, real time
    (12_500_000_000, None, None, 12_500_000_000),               # now, sim time
    (12_500_000_000, 20.25, None, 20_250_000_000),              # --at: absolute
    (SYSTEM_NOW, 1.5, None, 1_500_000_000),                     # --at in the past: kept
    (SYSTEM_NOW, None, 2.5, SYSTEM_NOW + 2_500_000_000),        # --in: after now
    (12_500_000_000, None, 0.0, 12_500_000_000),
])
def test_the_stamp_is_now_or_what_at_or_in_say(now, at, after, want):
    assert setpoint_stamp(now, at, after) == want


def test_a_stamp_beyond_int32_seconds_is_refused():
    with pytest.raises(ValueError, match=f'0 .. {STAMP_MAX_S} s'):
        setpoint_stamp(SYSTEM_NOW, after=float(STAMP_MAX_S))  # now + 2^31 s overflows
    assert setpoint_stamp(0, at=float(STAMP_MAX_S)) == STAMP_MAX_S * 1_000_000_000


@pytest.mark.parametrize('at, after, match', [
    (-2.0, None, '--at must be a time of 0 .. 2147483647 s'),
    (2.0**31, None, '--at must be a time of 0 .. 2147483647 s'),
    (float('nan'), None, '--at must be'),
    (None, -1.0, '--in must be 0 .. 2147483647 s after now'),
    (None, float('inf'), '--in must be'),
])
def test_times_no_stamp_holds_are_refused_before_anything_starts(at, after, match):
    assert match in check_times(at, after)


def test_the_report_names_the_base_and_a_past_at():
    assert describe(12_345_000_000, 'sim') == '12.345 s sim time'
    assert describe(SYSTEM_NOW, 'system').startswith('1798179079.123 s system time (')
    note = past_note(1_500_000_000, SYSTEM_NOW, 'system')
    assert 'applies at once' in note and 'system time' in note
    assert past_note(SYSTEM_NOW - 500_000_000, SYSTEM_NOW, 'system') is None


def _writer_heartbeat(xml):
    root = ET.fromstring(xml)
    ns = {'f': NAMESPACE}
    writers = root.findall('.//f:data_writer', ns)
    assert len(writers) == 1 and writers[0].get('is_default_profile') == 'true'
    return (int(writers[0].find('f:times/f:heartbeatPeriod/f:sec', ns).text),
            int(writers[0].find('f:times/f:heartbeatPeriod/f:nanosec', ns).text))


def test_the_fast_heartbeat_profile_without_a_user_profile():
    xml = profiles_with_fast_heartbeats(None)
    assert xml.startswith(f'<dds xmlns="{NAMESPACE}">')  # no ns0: prefix, Fast DDS needs none
    assert _writer_heartbeat(xml) == (0, 50_000_000)


def test_the_users_profile_is_kept_and_a_default_writer_of_theirs_wins():
    user = (f'<dds xmlns="{NAMESPACE}"><profiles><participant profile_name="mine" '
            'is_default_profile="true"><rtps><useBuiltinTransports>false'
            '</useBuiltinTransports></rtps></participant></profiles></dds>')
    merged = profiles_with_fast_heartbeats(user)
    assert 'profile_name="mine"' in merged and '<useBuiltinTransports>false' in merged
    assert _writer_heartbeat(merged) == (0, 50_000_000)
    theirs = user.replace('</profiles>', '<data_writer profile_name="w" '
                                         'is_default_profile="true"/></profiles>')
    assert profiles_with_fast_heartbeats(theirs) is None
    assert profiles_with_fast_heartbeats('<dds><oops') is None


def test_only_this_process_and_only_fast_dds_get_the_profile(tmp_path):
    user = tmp_path / 'user.xml'
    user.write_text(f'<profiles xmlns="{NAMESPACE}"><participant profile_name="p"/></profiles>')
    env = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(user)}
    written = use_fast_heartbeats(env)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == env['FASTDDS_DEFAULT_PROFILES_FILE'] \
        == str(written)
    assert 'profile_name="p"' in written.read_text()
    assert user.read_text().count('data_writer') == 0  # the user's file is not touched
    cyclone = {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}
    assert use_fast_heartbeats(cyclone) is None and cyclone == {
        'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'}


def test_samples_stamped_in_system_time_mean_real_time_without_waiting_out_the_clock():
    from de_bringup.tools.setpoint_stamp import DataProbe

    clock = ClockProbe(silence=2.0)
    clock.publishers(1, now=0.0)  # the real-time bench's silent /clock publisher
    data = DataProbe()
    assert time_base([clock], 0.05, data) == (None, None)
    data.heard(SYSTEM_NOW + 20_000_000, SYSTEM_NOW)  # a block stamped a block ahead
    assert time_base([clock], 0.05, data) == ('system', None)
    lockstep = DataProbe()
    lockstep.heard(41_718_000_000, SYSTEM_NOW)  # sim time: no evidence of real time
    assert time_base([clock], 0.05, lockstep) == (None, None)
    # a lockstep rig that stalls for 0.5 s is not taken for a real-time one
    assert time_base([clock], 0.5, lockstep) == (None, None)
    clock.heard(41_750_000_000)
    assert time_base([clock], 0.6, lockstep) == ('sim', clock)
