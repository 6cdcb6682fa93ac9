"""
A bag's ``metadata.yaml``: read with its field types checked, written atomically, merged per segment.

A segment is folded into its bag by moving its storage file up and merging its metadata; every
step may be repeated after an interruption.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
import shutil

import yaml

from de_rosbag.typestore import BagError

# libyaml's emitter: metadata.yaml is rewritten at every rotation and lists every segment.
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
_YAML_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)


def _count(where: str, value) -> int:
    """A message count of metadata.yaml: an integer >= 0, else the field is named."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f'{where} must be a message count (an integer >= 0), got {value!r}')
    return value


def _nanoseconds(where: str, entry, key: str) -> None:
    if entry is None:
        return
    value = entry.get(key) if isinstance(entry, dict) else entry
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f'{where}.{key} must be an integer number of nanoseconds, '
                         f'got {value!r}')


def check_metadata(info) -> None:
    """
    ValueError naming the first field of ``rosbag2_bagfile_information`` the tools read whose type
    is not rosbag2's (counts and times integers, paths strings).
    """
    if not isinstance(info, dict):
        raise ValueError('rosbag2_bagfile_information is not a mapping')
    if 'message_count' in info:
        _count('message_count', info['message_count'])
    _nanoseconds('starting_time', info.get('starting_time'), 'nanoseconds_since_epoch')
    _nanoseconds('duration', info.get('duration'), 'nanoseconds')
    paths = info.get('relative_file_paths', [])
    if not isinstance(paths, list) or not all(isinstance(n, str) and n for n in paths):
        raise ValueError(f'relative_file_paths must be a list of file names, got {paths!r}')
    for key in ('topics_with_message_count', 'files'):
        entries = info.get(key) or []
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise ValueError(f'{key} must be a list of mappings')
        for k, entry in enumerate(entries):
            if 'message_count' in entry:
                _count(f'{key}[{k}].message_count', entry['message_count'])
    for k, entry in enumerate(info.get('files') or []):
        if not isinstance(entry.get('path', ''), str):
            raise ValueError(f'files[{k}].path must be a file name, got {entry["path"]!r}')
        _nanoseconds(f'files[{k}].starting_time', entry.get('starting_time'),
                     'nanoseconds_since_epoch')
        _nanoseconds(f'files[{k}].duration', entry.get('duration'), 'nanoseconds')


def load_metadata(path: Path) -> dict:
    """A ``metadata.yaml``'s ``rosbag2_bagfile_information``, checked (:func:`check_metadata`)."""
    try:
        info = yaml.load(path.read_text(), Loader=_YAML_LOADER)['rosbag2_bagfile_information']
    except Exception as err:  # noqa: BLE001 - YAML and key errors alike
        msg = f'{path}: unreadable rosbag2 metadata ({type(err).__name__}: {err})'
        raise BagError(msg.replace('\n', ' ')) from None
    try:
        check_metadata(info)
    except ValueError as err:
        raise BagError(f'{path}: unusable rosbag2 metadata: {err}'.replace('\n', ' ')) from None
    return info


def write_metadata(bag: Path, info: dict) -> None:
    """Write ``bag/metadata.yaml`` atomically (a temporary file renamed over the old one)."""
    text = yaml.dump({'rosbag2_bagfile_information': info}, Dumper=_YAML_DUMPER,
                     default_flow_style=False)
    tmp = bag / 'metadata.yaml.tmp'
    tmp.write_text(text, 'utf8')
    with open(tmp, 'rb') as handle:
        os.fsync(handle.fileno())
    tmp.replace(bag / 'metadata.yaml')


def merge_metadata(total: dict | None, segment: dict) -> dict:
    """A new dict: the split bag's ``total`` (None: none) with ``segment``'s bag appended."""
    if total is None:
        merged = copy.deepcopy(segment)
    else:  # shallow: the file entries of total are shared, never changed
        merged = dict(total)
        merged['topics_with_message_count'] = copy.deepcopy(total['topics_with_message_count'])
        merged['relative_file_paths'] = (
            list(total['relative_file_paths']) + list(segment['relative_file_paths']))
        merged['files'] = list(total.get('files', [])) + copy.deepcopy(segment.get('files', []))
        merged['message_count'] = total['message_count'] + segment['message_count']
        custom = {**(total.get('custom_data') or {}), **(segment.get('custom_data') or {})}
        if custom:  # a key set while a later segment was written (the recorder's bench info)
            merged['custom_data'] = custom
        topics = merged['topics_with_message_count']
        for entry in segment['topics_with_message_count']:
            meta = entry['topic_metadata']
            same = next((t for t in topics if t['topic_metadata']['name'] == meta['name']
                         and t['topic_metadata']['type'] == meta['type']), None)
            if same is None:
                topics.append(copy.deepcopy(entry))
            else:
                same['message_count'] += entry['message_count']
    spans = [(f['starting_time']['nanoseconds_since_epoch'], f['duration']['nanoseconds'])
             for f in merged.get('files', []) if f.get('message_count', 0) > 0]
    if spans:
        start = min(s for s, _ in spans)
        merged['starting_time'] = {'nanoseconds_since_epoch': start}
        merged['duration'] = {'nanoseconds': max(s + d for s, d in spans) - start}
    return merged


def fold_segment(bag: Path, segment_dir: Path, total: dict | None = None) -> dict:
    """
    Move the closed one-file bag ``segment_dir``'s storage file into ``bag`` and index it
    (repeatable); returns the new metadata (``total`` None: read it).
    """
    segment = load_metadata(segment_dir / 'metadata.yaml')
    top = bag / 'metadata.yaml'
    if total is None and top.is_file():
        total = load_metadata(top)
    for name in segment['relative_file_paths']:
        src = segment_dir / Path(name).name
        if src.exists():
            src.replace(bag / Path(name).name)
    listed = set() if total is None else {Path(n).name for n in total['relative_file_paths']}
    if not listed.intersection(Path(n).name for n in segment['relative_file_paths']):
        total = merge_metadata(total, segment)
        write_metadata(bag, total)
    shutil.rmtree(segment_dir)
    return total


