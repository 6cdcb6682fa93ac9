"""Parameter descriptors carry the unit and the range; stamps round-trip in integer ns."""

import pytest
from builtin_interfaces.msg import Time
from de_interfaces.msg import SampleBlock

from de_node_common.params import check_choice
from de_node_common.params import float_param
from de_node_common.params import int_param
from de_node_common.params import NodeParameterError
from de_node_common.stamps import block_end_ns
from de_node_common.stamps import last_sample_ns
from de_node_common.stamps import last_sample_stamp
from de_node_common.stamps import set_stamp
from de_node_common.stamps import stamp_ns
from de_node_common.stamps import time_from_ns


def test_float_descriptor_holds_the_range_rclpy_enforces():
    d = float_param('probe amplitude, V', 0.0, 500.0)
    assert d.read_only
    r = d.floating_point_range[0]
    assert (r.from_value, r.to_value) == (0.0, 500.0)
    assert 'V' in d.description


def test_int_descriptor_has_step_one():
    d = int_param('block length, samples', 1, 65536, read_only=False)
    r = d.integer_range[0]
    assert (r.from_value, r.to_value, r.step, d.read_only) == (1, 65536, 1, False)


def test_a_choice_outside_the_set_names_the_parameter():
    assert check_choice('model', 'tube', ('tube', 'stack')) == 'tube'
    with pytest.raises(NodeParameterError, match=r'parameter model must be one of tube, stack'):
        check_choice('model', 'tubes', ('tube', 'stack'))


def test_stamps_round_trip_far_from_zero():
    ns = 1_750_000_000 * 1_000_000_000 + 123_456_789  # a 2025 wall-clock time
    assert stamp_ns(time_from_ns(ns)) == ns
    assert time_from_ns(ns).nanosec == 123_456_789


def test_a_stamp_refilled_in_place_holds_the_new_time_and_nothing_of_the_old():
    stamp = Time(sec=7, nanosec=999_999_999)
    for ns in (0, 1_500_000_001, 1_000_000_000 * (2**31 - 1) + 999_999_999, -250_000_000):
        set_stamp(stamp, ns)
        assert stamp == time_from_ns(ns)
        assert stamp_ns(stamp) == ns


def test_last_sample_of_a_block_is_n_minus_one_periods_later():
    # 32 samples at 1024 Hz: the last is 31/1024 s = 30.2734375 ms after the first.
    assert last_sample_ns(Time(sec=10, nanosec=0), 32, 1024.0) == 10_030_273_438
    block = SampleBlock(first_index=0, sample_rate=20_000.0, data=[0.0] * 20)
    block.header.stamp = Time(sec=1, nanosec=999_999_000)
    stamp = last_sample_stamp(block)
    assert (stamp.sec, stamp.nanosec) == (2, 949_000)  # 1.999999 s + 19 * 50 us = 2.000949 s
    assert block_end_ns(block) == 2_000_949_000
