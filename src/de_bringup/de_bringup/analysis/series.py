"""
A bag as tables and plots (no rclpy here): topic counts and rates, series, plot data.

Series (``t`` in s, one array per field, a SampleBlock's ``data`` per sample) are read by
:mod:`de_rosbag.reader` in one pass; :func:`bag_info` is what ``de_bag info`` prints,
:func:`plot_data` what ``de_bag plot`` draws. A segmented bag reads as one, its closed segments
in order; a segment a killed recorder left is skipped with one warning line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from de_rosbag.reader import read_topics
from de_rosbag.typestore import BagError
from de_rosbag.opening import closing_bag
from de_rosbag.typestore import interface_msg_dir
from de_rosbag.units import enum_field
from de_rosbag.units import field_unit
from de_rosbag.units import load_units
from de_rosbag.units import resolve_unit


def topic_summary(path: Path | str) -> list[tuple[str, str, int]]:
    """(topic, type, message count) of every topic in a bag, sorted by topic."""
    with closing_bag(path) as reader:
        rows = [(c.topic, c.msgtype, c.msgcount) for c in reader.connections]
    return sorted(rows)


def read_series(path: Path | str, topic: str, fields: list[str], *,
                setpoints_in_force: bool = False) -> dict[str, np.ndarray]:
    """``fields`` of every message on ``topic``, by :func:`~de_rosbag.reader.read_topics`."""
    (series,) = read_topics(path, {topic: fields},
                            setpoints_in_force=setpoints_in_force).values()
    return series


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag: type, message count, first and last receive times, ns (None: none)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int | None
    last_ns: int | None

    @property
    def rate(self) -> float | None:
        """Mean message rate over the topic's own span, Hz (None below two messages)."""
        if self.count < 2 or self.first_ns is None or self.last_ns <= self.first_ns:
            return None
        return (self.count - 1) / ((self.last_ns - self.first_ns) * 1e-9)


@dataclass(frozen=True)
class BagInfo:
    """``ros2 bag info`` of a bag: files, size (bytes), first/last receive ns, topic rates."""

    storage: str
    files: list[str]
    size: int
    start_ns: int | None
    end_ns: int | None
    topics: list[TopicInfo]

    @property
    def messages(self) -> int:
        """Messages in the bag."""
        return sum(t.count for t in self.topics)

    @property
    def duration_ns(self) -> int:
        """From the first to the last message, ns (0 in an empty bag)."""
        return 0 if self.start_ns is None else self.end_ns - self.start_ns


def bag_info(path: Path | str) -> BagInfo:
    """Files, size, storage, start, end, per-topic counts and rates (BagError: no bag)."""
    with closing_bag(path) as reader:
        meta = yaml.safe_load((Path(path) / 'metadata.yaml').read_text())
        meta = meta['rosbag2_bagfile_information']
        types: dict[str, str] = {}
        counts: dict[str, int] = {}
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        for conn in reader.connections:
            types.setdefault(conn.topic, conn.msgtype)
            counts.setdefault(conn.topic, 0)
        try:
            for conn, stamp, _ in reader.messages():
                counts[conn.topic] += 1
                if conn.topic not in first or stamp < first[conn.topic]:
                    first[conn.topic] = stamp
                if conn.topic not in last or stamp > last[conn.topic]:
                    last[conn.topic] = stamp
        except Exception as err:  # noqa: BLE001 - rosbags raises many types for broken files
            raise BagError(f'{path}: cannot read the bag ({type(err).__name__}: {err})'
                           .replace('\n', ' ')) from None
    files = [Path(f).name for f in meta.get('relative_file_paths', [])]
    size = sum(p.stat().st_size for f in meta.get('relative_file_paths', [])
               if (p := Path(path) / f).is_file())
    topics = [TopicInfo(t, types[t], counts[t], first.get(t), last.get(t))
              for t in sorted(types)]
    return BagInfo(str(meta.get('storage_identifier', '?')), files, size,
                   min(first.values(), default=None), max(last.values(), default=None), topics)


def parse_series_specs(items: list[str]) -> list[tuple[str, str]]:
    """``(topic, field)`` pairs of ``TOPIC:FIELD ...`` or ``TOPIC FIELD ...`` (else BagError)."""
    with_colon = [':' in item for item in items]
    if items and all(with_colon):
        pairs = [tuple(item.split(':', 1)) for item in items]
        bad = [item for item, (t, f) in zip(items, pairs) if not t or not f or ':' in f]
        if bad:
            raise BagError(f'{bad[0]!r} is no TOPIC:FIELD series (e.g. truth:displacement)')
        return pairs
    if any(with_colon):
        raise BagError('give every series as TOPIC:FIELD, or one TOPIC and its FIELDs, '
                       f'not both: {" ".join(items)}')
    if len(items) < 2:
        raise BagError('give TOPIC:FIELD series (truth:displacement strain:displacement), '
                       'or TOPIC FIELD...')
    return [(items[0], f) for f in items[1:]]


@dataclass(frozen=True)
class PlotSeries:
    """One ``topic:field`` series: ``t`` in s from :attr:`PlotData.zero`, its unit (or None)."""

    topic: str
    field: str
    msgtype: str
    unit: str | None
    t: np.ndarray
    y: np.ndarray

    @property
    def label(self) -> str:
        """``/truth:displacement [m]``."""
        return f'{self.topic}:{self.field}' + (f' [{self.unit}]' if self.unit else '')


@dataclass(frozen=True)
class PlotData:
    """Series on one time axis from ``zero`` (s: bag start or first stamp) to ``end`` s."""

    series: list[PlotSeries]
    zero: float
    end: float
    bag_time: bool


def resolve_topic(topic: str, namespace: str = '') -> str:
    """A topic as ROS resolves it in ``namespace``: ``truth`` in ``act1`` is ``/act1/truth``."""
    if topic.startswith('/'):
        return topic
    namespace = namespace.strip('/')
    return f'/{namespace}/{topic}' if namespace else f'/{topic}'


def plot_data(path: Path | str, specs: list[tuple[str, str]], namespace: str = '') -> PlotData:
    """
    ``(topic, field)`` series with their ``.msg`` units from the bag's start, a relative topic
    under ``namespace`` (a rig's: ``truth`` in ``/act1`` is ``/act1/truth``); BagError: none.
    """
    table = load_units(interface_msg_dir())
    with closing_bag(path) as reader:
        start, end = reader.start_time * 1e-9, (reader.end_time - 1) * 1e-9
        types = {c.topic: c.msgtype for c in reader.connections}
    specs = [(resolve_topic(t, namespace), f) for t, f in specs]
    for name, _ in specs:
        under = sorted({t[:-len(name)] for t in types if t.endswith(name) and t != name})
        if name not in types and under:  # a rig's topic asked for without its namespace
            raise BagError(f'{path}: no topic {name}; the bag has it under '
                           + ', '.join(under) + f' (give --namespace {under[0]})')
    by_topic: dict[str, list[str]] = {}
    for name, field in specs:
        by_topic.setdefault(name, [])
        if field not in by_topic[name]:
            by_topic[name].append(field)
    wanted: dict[str, list[str]] = {}
    for name, fields in by_topic.items():
        extra = []
        selector = enum_field(table, types.get(name, ''))
        if selector and selector not in fields and any(
                isinstance(field_unit(table, types[name], f, name), tuple) for f in fields):
            extra = [selector]
        wanted[name] = fields + extra
    read = read_topics(path, wanted, setpoints_in_force=True)
    series = []
    for name, field in specs:
        msgtype = types[name]
        data = read[name]
        unit = field_unit(table, msgtype, field, name)
        if isinstance(unit, tuple):
            unit = resolve_unit(table, msgtype, unit, data[enum_field(table, msgtype)])
        series.append(PlotSeries(name, field, msgtype, unit, data['t'], data[field]))
    stamped = [s.t for s in series if len(s.t)]
    slack = max(60.0, end - start)
    bag_time = all(t.min() >= start - slack and t.max() <= end + slack for t in stamped)
    if not bag_time:  # the bag's receive times say nothing of the stamps' time base
        start = min(float(t.min()) for t in stamped)
        end = max(float(t.max()) for t in stamped)
    series = [PlotSeries(s.topic, s.field, s.msgtype, s.unit, s.t - start, s.y)
              for s in series]
    return PlotData(series, start, end - start, bag_time)
