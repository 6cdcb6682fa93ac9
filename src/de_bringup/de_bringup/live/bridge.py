"""
The ``live_view`` node: every topic of a rig (its namespace) served to Foxglove clients over the
Foxglove WebSocket protocol, as the CDR bytes the rig publishes with their ``ros2msg`` schemas,
plus each ``SampleBlock`` topic as a per-sample series (``<topic>/samples``, JSON ``{value,
index}`` at each sample's time) that the app's Plot panel draws as one line.

Topics are found in the graph once a second; each subscription matches its publishers' QoS and
takes raw bytes (only sample blocks are deserialised).
"""

from __future__ import annotations

import importlib
import json

import foxglove
from foxglove import Schema
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
from rclpy.serialization import deserialize_message

from de_rosbag.typestore import make_typestore
from de_rosbag.typestore import message_definition
from de_bringup.live.channels import PublisherQos
from de_bringup.live.channels import SAMPLE_SCHEMA
from de_bringup.live.channels import SAMPLE_SUFFIX
from de_bringup.live.channels import sample_messages
from de_bringup.live.channels import subscription_qos
from de_node_common.stamps import stamp_ns

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'
DEPTH = 1000  # as a recorder: a burst of blocks is not lost


def message_class(type_name: str):
    """The Python class of ``pkg/msg/Name``; None when it is not installed."""
    pkg, _, name = type_name.partition('/msg/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        return None


class LiveViewNode(Node):
    """Serves the topics under its namespace to Foxglove WebSocket clients."""

    def __init__(self, *, host: str = '127.0.0.1', port: int = 8765, decimation: int = 1,
                 **kwargs) -> None:
        super().__init__('live_view', **kwargs)
        self.decimation = decimation
        self._typestore = make_typestore()
        self._foxglove = foxglove.Context()
        self.server = foxglove.start_server(name=f'de rig {self.get_namespace()}', host=host,
                                            port=port, context=self._foxglove)
        self._channels: dict[str, foxglove.Channel] = {}
        self._samples: dict[str, foxglove.Channel] = {}
        self.skipped: dict[str, str] = {}  # topic -> why it is not served
        self.served = 0  # messages logged to the channels
        self.create_timer(1.0, self.discover)
        self.discover()

    def _ours(self, topic: str) -> bool:
        ns = self.get_namespace().rstrip('/')
        return not ns or topic.startswith(ns + '/')

    def discover(self) -> None:
        """Serve every topic of the namespace not served yet whose type is known."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._channels or topic in self.skipped or not self._ours(topic):
                continue
            if topic.endswith(SAMPLE_SUFFIX) or topic == '/rosout':
                continue
            problem = self._serve(topic, types)
            if problem:
                self.skipped[topic] = problem
                self.get_logger().warning(f'{topic} not served: {problem}')

    def _serve(self, topic: str, types: list[str]) -> str:
        if len(types) != 1:
            return f'{len(types)} types ({", ".join(types)})'
        type_name = types[0]
        cls = message_class(type_name)
        if cls is None or type_name not in self._typestore.fielddefs:
            return f'type {type_name} is not installed'
        offers = [PublisherQos(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE,
                               p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL)
                  for p in self.get_publishers_info_by_topic(topic)]
        if not offers:
            return ''  # no publisher yet: looked at again at the next discovery
        reliable, latched = subscription_qos(offers)
        schema = Schema(name=type_name, encoding='ros2msg',
                        data=message_definition(self._typestore, type_name).encode())
        self._channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding='cdr',
                                                 context=self._foxglove)
        if type_name == SAMPLE_BLOCK:
            self._samples[topic] = foxglove.Channel(
                topic + SAMPLE_SUFFIX, message_encoding='json', context=self._foxglove,
                schema=Schema(name='de_sample', encoding='jsonschema', data=SAMPLE_SCHEMA))
        qos = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        self.create_subscription(cls, topic, lambda raw, t=topic, c=cls: self._on(t, c, raw),
                                 qos, raw=True)
        extra = f', per sample on {topic}{SAMPLE_SUFFIX}' if topic in self._samples else ''
        self.get_logger().info(f'serving {topic} ({type_name}{extra})')
        return ''

    def _on(self, topic: str, cls, raw: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        self._channels[topic].log(raw, log_time=now)
        self.served += 1
        samples = self._samples.get(topic)
        if samples is None:
            return
        block = deserialize_message(raw, cls)
        if not block.sample_rate > 0.0:
            return  # no sample times (the contract's checks say so in the rig's own logs)
        for ns, message in sample_messages(block.first_index, stamp_ns(block.header.stamp),
                                           block.sample_rate, block.data, self.decimation):
            samples.log(json.dumps(message).encode(), log_time=ns)

    def destroy_node(self) -> None:
        self.server.stop()
        super().destroy_node()
