"""
The QoS a bag keeps of a topic (its publishers' offers, rosbag2 metadata version 9) and the QoS a replay offers.

DDS discovery does not carry a publisher's history and depth: rmw reports them as ``unknown``
and 0, and so does the bag, as rosbag2's.
"""

from __future__ import annotations

from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability
from rosbags.interfaces import QosHistory
from rosbags.interfaces import QosLiveliness
from rosbags.interfaces import QosReliability
from rosbags.interfaces import QosTime

def _duration(value) -> QosTime:
    """A QoS duration (an rclpy Duration, or ns) as rosbag2 writes it: sec and nsec."""
    ns = int(getattr(value, 'nanoseconds', value))
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def offered_qos(profile) -> Qos:
    """One offered QoS profile as a bag keeps it, from a ``QoSProfile``-like object."""
    def policy(enum, value):
        try:
            return enum(int(value))
        except ValueError:
            return enum['UNKNOWN']

    return Qos(policy(QosHistory, profile.history), int(profile.depth),
               policy(QosReliability, profile.reliability),
               policy(QosDurability, profile.durability), _duration(profile.deadline),
               _duration(profile.lifespan), policy(QosLiveliness, profile.liveliness),
               _duration(profile.liveliness_lease_duration),
               bool(profile.avoid_ros_namespace_conventions))


def replay_qos(profiles, default_depth: int) -> Qos | None:
    """
    The QoS to offer when replaying a topic, as rosbag2's ``adapt_offer_to_recorded_offers``
    chooses it.

    :returns: the profile every publisher offered, or None (reliable, volatile) when none was
        recorded or they differed; depth ``default_depth`` where unknown.
    """
    profiles = list(profiles)
    if not profiles:
        return None
    first = profiles[0]
    if any((p.reliability, p.durability, p.deadline, p.liveliness, p.liveliness_lease_duration)
           != (first.reliability, first.durability, first.deadline, first.liveliness,
               first.liveliness_lease_duration) for p in profiles[1:]):
        return None
    if first.history == QosHistory.KEEP_ALL or (
            first.history == QosHistory.KEEP_LAST and first.depth > 0):
        return first
    return first._replace(history=QosHistory.KEEP_LAST, depth=default_depth)


