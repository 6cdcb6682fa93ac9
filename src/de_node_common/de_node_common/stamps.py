"""
ROS stamps as integer nanoseconds, and the stamp of a block's last sample.

A :class:`de_interfaces.msg.SampleBlock` stamps its first sample; sample ``k`` is at
``stamp + k / sample_rate``. Integer nanoseconds keep a long run's stamps exact. The per-block
paths refill a message's stamp in place (:func:`set_stamp`) and read a serialised ``/clock``
without building a message (:func:`clock_ns`).
"""

from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from de_interfaces.msg import SampleBlock


def stamp_ns(stamp: Time) -> int:
    """A ROS stamp in integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def time_from_ns(ns: int) -> Time:
    """Integer nanoseconds as a ROS stamp."""
    stamp = Time()
    set_stamp(stamp, ns)
    return stamp


def set_stamp(stamp: Time, ns: int) -> None:
    """Refill the ROS stamp ``stamp`` with integer nanoseconds ``ns`` (no new message)."""
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


# A serialised rosgraph_msgs/Clock: the 4-byte CDR encapsulation header (its second byte 1
# for little-endian, 0 for big-endian), then the stamp's int32 sec and uint32 nanosec.
_CLOCK_STAMP = {1: struct.Struct('<iI'), 0: struct.Struct('>iI')}


def clock_ns(data: bytes) -> int:
    """The time of a serialised ``rosgraph_msgs/Clock`` message, ns (no message built)."""
    sec, nanosec = _CLOCK_STAMP[data[1]].unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def stamp_of(index: int, sample_rate: float, offset_ns: int = 0) -> Time:
    """
    Time of stream index ``index`` (sample ``index`` at ``index / sample_rate``) as a ROS stamp.

    :param offset_ns: the time of index 0, ns (0 in lockstep; the start time in real time).
    """
    return time_from_ns(offset_ns + round(index * 1e9 / sample_rate))


def last_sample_ns(first_stamp: Time, n_samples: int, sample_rate: float) -> int:
    """Time of the last of ``n_samples`` samples whose first is at ``first_stamp``, ns."""
    return stamp_ns(first_stamp) + round((n_samples - 1) * 1e9 / sample_rate)


def block_end_ns(block: SampleBlock) -> int:
    """Time of the last sample of a non-empty ``block``, ns (its header stamps the first)."""
    return last_sample_ns(block.header.stamp, len(block.data), block.sample_rate)


def last_sample_stamp(block: SampleBlock) -> Time:
    """Stamp of the last sample of a non-empty ``block`` (its header stamps the first)."""
    return time_from_ns(block_end_ns(block))
