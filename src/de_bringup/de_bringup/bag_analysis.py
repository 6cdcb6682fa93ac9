"""
Turn a bag's messages into time series (no rclpy here): the basis of tables, CSV and plots.

A series is a dict of equal-length numpy arrays: ``t`` (s) and one array per field. The time
of a message is its ``header.stamp`` when it has one (the sample time the bench or estimator
gave it), else the bag's receive timestamp. A ``SampleBlock`` is expanded sample by sample:
field ``data`` gives one row per sample at ``stamp + k / sample_rate``, with its stream
``index``.

A segmented bag (``segment_duration`` of the recorder, see :mod:`de_bringup.bag_io`) reads
as one bag, its closed segments in order; a segment a killed recorder left is skipped with
one warning line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from de_bringup.bag_io import BagError
from de_bringup.bag_io import closing_bag


def topic_summary(path: Path | str) -> list[tuple[str, str, int]]:
    """(topic, type, message count) of every topic in a bag, sorted by topic."""
    with closing_bag(path) as reader:
        rows = [(c.topic, c.msgtype, c.msgcount) for c in reader.connections]
    return sorted(rows)


def _field(msg, dotted: str):
    value = msg
    for part in dotted.split('.'):
        try:
            value = getattr(value, part)
        except AttributeError:
            msg_type = type(msg).__name__
            raise BagError(f'{msg_type} has no field {dotted!r}') from None
    if np.ndim(value) > 0 or not isinstance(value, (int, float, np.number)):
        raise BagError(f'{type(msg).__name__}.{dotted} is not a number (arrays: only the data '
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


def _messages(path, reader, conns):
    """
    (receive time, message) of ``conns``; a broken file or message is a :class:`BagError`.
    """
    try:
        for conn, bag_time, raw in reader.messages(connections=conns):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as err:  # noqa: BLE001 - rosbags' deserialization errors
                raise BagError(f'{path}: a {conn.topic} message does not decode '
                               f'({type(err).__name__}: {err})'.replace('\n', ' ')) from None
            yield bag_time, msg
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for broken files
        raise BagError(f'{path}: cannot read the bag ({type(err).__name__}: {err})'
                       .replace('\n', ' ')) from None


def read_series(path: Path | str, topic: str, fields: list[str]) -> dict[str, np.ndarray]:
    """
    Read ``fields`` of every message on ``topic``.

    :param topic: the topic as recorded (``/voltage``; a name without ``/`` is made absolute).
    :param fields: message fields (dotted for nested ones); ``data`` of a SampleBlock is
        expanded per sample, and ``index`` then gives each sample's stream index.
    :raises BagError: missing bag, unknown topic or unknown field.
    """
    if not topic.startswith('/'):
        topic = '/' + topic
    if not fields:
        raise BagError('no fields given')
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            known = ', '.join(sorted({c.topic for c in reader.connections})) or 'none'
            raise BagError(f'{path}: no topic {topic} (topics: {known})')
        is_block = conns[0].msgtype == 'de_interfaces/msg/SampleBlock'
        times: list = []
        columns: dict[str, list] = {f: [] for f in fields}
        for bag_time, msg in _messages(path, reader, conns):
            t0 = _stamp(msg, bag_time)
            if is_block and ('data' in fields or 'index' in fields):
                n = len(msg.data)
                times.append(t0 + np.arange(n) / msg.sample_rate)
                for f in fields:
                    if f == 'data':
                        columns[f].append(np.asarray(msg.data, dtype=float))
                    elif f == 'index':
                        columns[f].append(msg.first_index + np.arange(n))
                    else:
                        columns[f].append(np.full(n, _field(msg, f)))
            else:
                times.append(np.array([t0]))
                for f in fields:
                    columns[f].append(np.array([_field(msg, f)]))
    if not times:
        return {'t': np.zeros(0), **{f: np.zeros(0) for f in fields}}
    return {'t': np.concatenate(times), **{f: np.concatenate(v) for f, v in columns.items()}}
