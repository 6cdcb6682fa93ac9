"""
What the live view serves for each ROS topic, without ROS: the subscription's QoS matched to
the publishers, the channel's ``ros2msg`` schema, and the per-sample series of a
``SampleBlock`` topic as JSON messages stamped with each sample's time.
"""

from __future__ import annotations

from dataclasses import dataclass
import json

# The per-sample series of a SampleBlock topic: one message per sample, at the sample's time.
SAMPLE_SCHEMA = json.dumps({
    'type': 'object',
    'title': 'one sample of a SampleBlock stream',
    'properties': {
        'value': {'type': 'number', 'description': 'the sample, in the topic unit (V, A)'},
        'index': {'type': 'integer', 'description': 'its stream index'},
    },
}).encode()
SAMPLE_SUFFIX = '/samples'


@dataclass(frozen=True)
class PublisherQos:
    """What one publisher of a topic offers."""

    reliable: bool
    transient_local: bool


def subscription_qos(offers: list[PublisherQos]) -> tuple[bool, bool]:
    """(reliable, transient_local) that match every publisher: each where all offer it."""
    if not offers:
        return True, False
    return all(o.reliable for o in offers), all(o.transient_local for o in offers)


def sample_messages(first_index: int, first_ns: int, sample_rate: float, data,
                    decimation: int) -> list[tuple[int, dict]]:
    """(time ns, {'value', 'index'}) of a block's samples whose index ``decimation`` divides."""
    start = (-first_index) % decimation
    return [(first_ns + round(k * 1e9 / sample_rate),
             {'value': float(data[k]), 'index': first_index + k})
            for k in range(start, len(data), decimation)]
