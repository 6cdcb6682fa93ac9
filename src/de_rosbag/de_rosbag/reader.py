"""
A bag's messages as time series (no rclpy here): ``t`` (s) and one numpy array per field.

A message's time is its ``header.stamp`` when it has one, else its receive stamp; a
``SampleBlock`` is expanded per sample at ``stamp + k / sample_rate`` with its stream
``index``. :func:`read_topics` reads every topic asked for in one pass over the bag, each
topic's messages in the bag's order (docs/BAGS.md, "Time series").
"""

from __future__ import annotations

from collections.abc import Collection
from collections.abc import Iterator
from collections.abc import Mapping
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from de_rosbag.typestore import BagError
from de_rosbag.opening import bag_custom_data
from de_node_common.codes import SAFE_LAST_INDEX
from de_rosbag.opening import closing_bag

SAMPLE_BLOCK = 'de_interfaces/msg/SampleBlock'
SETPOINT = 'de_interfaces/msg/Setpoint'


def _short(msgtype: str) -> str:
    """``de_interfaces/msg/BenchTruth`` for rosbags' ``de_interfaces__msg__BenchTruth``."""
    parts = msgtype.split('__')
    return '/'.join(parts) if len(parts) == 3 else msgtype


def _field(msg, dotted: str, msgtype: str = ''):
    """The number at ``dotted`` in ``msg`` (a time in s); ``msgtype`` names it in errors."""
    value = msg
    name = msgtype or _short(type(msg).__name__)
    for part in dotted.split('.'):
        try:
            value = getattr(value, part)
        except AttributeError:
            raise BagError(f'{name} has no field {dotted!r}') from None
    if hasattr(value, 'sec') and hasattr(value, 'nanosec'):  # builtin_interfaces/Time
        return value.sec + value.nanosec * 1e-9
    if hasattr(value, '__dataclass_fields__'):  # a nested message
        inner = ', '.join(f'{dotted}.{f}' for f in value.__dataclass_fields__
                          if not f.startswith('__') and not isinstance(getattr(value, f), str))
        raise BagError(f'{name}.{dotted} is not a number but a message: give one of its '
                       f'fields ({inner})')
    if np.ndim(value) > 0 or not isinstance(value, (int, float, np.number)):
        raise BagError(f'{name}.{dotted} is not a number (arrays: only the data '
                       'of a SampleBlock can be exported)')
    return value


def _stamp(msg, bag_time_ns: int) -> float:
    header = getattr(msg, 'header', None)
    if header is not None:
        return header.stamp.sec + header.stamp.nanosec * 1e-9
    clock = getattr(msg, 'clock', None)  # rosgraph_msgs/Clock
    if clock is not None:
        return clock.sec + clock.nanosec * 1e-9
    return bag_time_ns * 1e-9


def messages(path, reader, conns) -> Iterator[tuple[object, int, object]]:
    """(connection, receive ns, message) of ``conns`` in bag order; BagError if undecodable."""
    try:
        for conn, bag_time, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as err:  # noqa: BLE001 - rosbags' deserialization errors
                raise BagError(f'{path}: a {conn.topic} message does not decode '
                               f'({type(err).__name__}: {err})'.replace('\n', ' ')) from None
            yield conn, bag_time, msg
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for broken files
        raise BagError(f'{path}: cannot read the bag ({type(err).__name__}: {err})'
                       .replace('\n', ' ')) from None


class _Columns:
    """The growing series of one topic: per message, its times and one chunk per field."""

    def __init__(self, msgtype: str, fields: Sequence[str], in_force: bool = False) -> None:
        self.msgtype = msgtype
        self.in_force = in_force and msgtype == SETPOINT  # t: not before the arrival
        self.fields = list(fields)
        self.expand = msgtype == SAMPLE_BLOCK and ('data' in fields or 'index' in fields)
        self.times: list = []
        self.columns: dict[str, list] = {f: [] for f in self.fields}

    def add(self, bag_time: int, msg) -> None:
        t0 = _stamp(msg, bag_time)
        if self.in_force:
            t0 = max(t0, bag_time * 1e-9)
        if self.expand:
            n = len(msg.data)
            self.times.append(t0 + np.arange(n) / msg.sample_rate)
            for f in self.fields:
                if f == 'data':
                    self.columns[f].append(np.asarray(msg.data, dtype=float))
                elif f == 'index':
                    self.columns[f].append(msg.first_index + np.arange(n))
                else:
                    self.columns[f].append(np.full(n, _field(msg, f, self.msgtype)))
        else:
            self.times.append(np.array([t0]))
            for f in self.fields:
                self.columns[f].append(np.array([_field(msg, f, self.msgtype)]))

    def series(self) -> dict[str, np.ndarray]:
        if not self.times:
            return empty_series(self.fields)
        return {'t': np.concatenate(self.times),
                **{f: np.concatenate(v) for f, v in self.columns.items()}}


def empty_series(fields: Sequence[str]) -> dict[str, np.ndarray]:
    """The series of a topic without messages: ``t`` and every field empty."""
    return {'t': np.zeros(0), **{f: np.zeros(0) for f in fields}}


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def run_origin(path: Path | str) -> float:
    """Start of a system-time bag, s: its first ``voltage`` stamp (0 in sim time or without)."""
    if bag_custom_data(path).get('time_base') != 'system':
        return 0.0
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections
                 if c.msgtype == SAMPLE_BLOCK and c.topic.endswith('/voltage')]
        for _, bag_time, msg in messages(path, reader, conns):
            return _stamp(msg, bag_time)
    return 0.0


def run_end(path: Path | str, prefix: str = '') -> float | None:
    """Run end, s: the first command with ``last_index`` ``SAFE_LAST_INDEX`` (None: none)."""
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == prefix + '/command']
        for _, bag_time, msg in messages(path, reader, conns):
            if msg.last_index == SAFE_LAST_INDEX:
                return _stamp(msg, bag_time)
    return None


def rig_namespace(known: Collection[str], wanted: Collection[str]) -> str:
    """The one namespace (``/act1``) all asked topics are under, or ''."""
    if any(t in known for t in wanted):
        return ''
    prefixes = {k[:-len(t)] for t in wanted for k in known
                if k.endswith(t) and len(k) > len(t) and k[:-len(t)].startswith('/')}
    return prefixes.pop() if len(prefixes) == 1 else ''


def read_topics(path: Path | str, wanted: Mapping[str, Sequence[str]], *,
                optional: Collection[str] = (),
                setpoints_in_force: bool = False,
                as_run: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """
    Read ``fields`` of every message on each topic of ``wanted``, in one pass over the bag.

    :param wanted: topic (made absolute) -> dotted fields; a SampleBlock's ``data`` per sample,
        with ``index``.
    :param optional: topics the bag may lack (empty series).
    :param setpoints_in_force: a ``Setpoint``'s ``t`` is the later of its stamp and its arrival.
    :param as_run: times from :func:`run_origin`, a one-rig bag under the root names.
    :raises BagError: missing bag, a missing topic not in ``optional``, no or an unknown field.
    """
    wanted = {_absolute(t): list(f) for t, f in wanted.items()}
    optional = {_absolute(t) for t in optional}
    for fields in wanted.values():
        if not fields:
            raise BagError('no fields given')
    with closing_bag(path) as reader:
        known = {c.topic for c in reader.connections}
        prefix = rig_namespace(known, wanted) if as_run else ''
        if prefix:  # read the rig's topics, keyed by the names asked for
            known = {t[len(prefix):] for t in known if t.startswith(prefix + '/')}
        for topic in wanted:
            if topic not in known and topic not in optional:
                names = ', '.join(sorted(known)) or 'none'
                raise BagError(f'{path}: no topic {topic} (topics: {names})')
        name_of = {prefix + t: t for t in wanted}
        conns = [c for c in reader.connections if c.topic in name_of]
        columns: dict[str, _Columns] = {}
        for c in conns:  # the first connection of a topic gives its type
            name = name_of[c.topic]
            columns.setdefault(name, _Columns(c.msgtype, wanted[name], setpoints_in_force))
        if conns:
            for conn, bag_time, msg in messages(path, reader, conns):
                columns[name_of[conn.topic]].add(bag_time, msg)
    read = {t: columns[t].series() if t in columns else empty_series(f)
            for t, f in wanted.items()}
    if as_run and bag_custom_data(path).get('time_base') == 'system':
        end = run_end(path, prefix)  # (a lockstep bench ends with its run)
        for series in read.values():
            if end is not None:  # what a bench that runs on recorded after the run's stop
                keep = series['t'] <= end
                for field in series:
                    series[field] = series[field][keep]
        origin = run_origin(path)
        if origin:
            for series in read.values():
                series['t'] = series['t'] - origin
    return read
