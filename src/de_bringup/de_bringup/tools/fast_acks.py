"""
A Fast DDS profile for a short-lived tool: heartbeats every 50 ms, so a send is confirmed at once.

:func:`use_fast_heartbeats`, before ``rclpy.init``, copies the user's profiles file
(``FASTDDS_DEFAULT_PROFILES_FILE`` / ``FASTRTPS_DEFAULT_PROFILES_FILE``) with a default
``data_writer`` profile added into a temporary one and points both variables at it (this process
only; nothing for another RMW or a file that does not parse). No rclpy here.
"""

from __future__ import annotations

import atexit
import os
from pathlib import Path
import tempfile
import xml.etree.ElementTree as ET

NAMESPACE = 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'
HEARTBEAT_NS = 50_000_000  # the writers' heartbeat period, ns
VARIABLES = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE')


def _local(tag: str) -> str:
    return tag.rsplit('}', 1)[-1]


def profiles_with_fast_heartbeats(text: str | None) -> str | None:
    """
    ``text`` with a default ``data_writer`` heartbeat (:data:`HEARTBEAT_NS`), or None: leave it.
    """
    if text is None:
        root = ET.Element(f'{{{NAMESPACE}}}dds')
    else:
        try:
            root = ET.fromstring(text)
        except ET.ParseError:
            return None
    ns = root.tag[:-len(_local(root.tag))]  # '{uri}' or ''
    if ns:  # written back as the default namespace: Fast DDS's parser takes no prefixes
        ET.register_namespace('', ns[1:-1])
    if _local(root.tag) == 'profiles':
        profiles = root
    elif _local(root.tag) == 'dds':
        profiles = next((e for e in root if _local(e.tag) == 'profiles'), None)
        if profiles is None:
            profiles = ET.SubElement(root, f'{ns}profiles')
    else:
        return None
    for element in profiles.iter():
        if (_local(element.tag) in ('data_writer', 'publisher')
                and element.get('is_default_profile', '').lower() == 'true'):
            return None
    writer = ET.SubElement(profiles, f'{ns}data_writer',
                           profile_name='de_tool_fast_heartbeat', is_default_profile='true')
    period = ET.SubElement(ET.SubElement(writer, f'{ns}times'), f'{ns}heartbeatPeriod')
    ET.SubElement(period, f'{ns}sec').text = str(HEARTBEAT_NS // 1_000_000_000)
    ET.SubElement(period, f'{ns}nanosec').text = str(HEARTBEAT_NS % 1_000_000_000)
    return ET.tostring(root, encoding='unicode')


def use_fast_heartbeats(environ=os.environ) -> Path | None:
    """Fast writer heartbeats for this process (before ``rclpy.init``): the file, or None."""
    rmw = environ.get('RMW_IMPLEMENTATION', '')
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return None
    given = next((environ[v] for v in VARIABLES if environ.get(v)), None)
    try:
        text = None if given is None else Path(given).read_text()
    except (OSError, UnicodeDecodeError):
        return None
    merged = profiles_with_fast_heartbeats(text)
    if merged is None:
        return None
    fd, name = tempfile.mkstemp(prefix='de_tool_fastdds_', suffix='.xml')
    with os.fdopen(fd, 'w') as out:
        out.write(merged)
    atexit.register(Path(name).unlink, missing_ok=True)
    for variable in VARIABLES:
        environ[variable] = name
    return Path(name)
