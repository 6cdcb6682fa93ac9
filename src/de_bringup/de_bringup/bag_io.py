"""
rosbag2 files of this project, written and read with ``rosbags`` (no rclpy here).

Writing: :class:`BagWriter` keeps one ``rosbags`` writer open outside any ``with`` block and
closes it explicitly, because rosbags 0.11.9 aborts (deletes) a bag when an exception passes
through ``with Writer(...)``. A failed write is counted and reported, never allowed to take
the recording with it; :meth:`BagWriter.close` is idempotent and is called on SIGINT, SIGTERM
and normal end by the recorder node.

Reading: :func:`open_bag` opens an MCAP or SQLite3 bag with the Jazzy typestore and our
``de_interfaces`` types, and turns every way a bag can be missing or broken into a
:class:`BagError` with a one-line message.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import Stores
from rosbags.typesys import get_typestore
from rosbags.typesys.store import Typestore

INTERFACE_PACKAGE = 'de_interfaces'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


class BagError(Exception):
    """A bag could not be written or read; the message is one line for the user."""


def interface_msg_dir() -> Path:
    """Directory of the installed ``de_interfaces`` ``.msg`` files."""
    try:
        from ament_index_python.packages import get_package_share_directory
        from ament_index_python.packages import PackageNotFoundError
    except ImportError:  # pragma: no cover - ament_index_python comes with any ROS 2
        get_package_share_directory = None
    if get_package_share_directory is not None:
        try:
            path = Path(get_package_share_directory(INTERFACE_PACKAGE)) / 'msg'
            if path.is_dir():
                return path
        except (PackageNotFoundError, ValueError, KeyError):
            pass
    # A source checkout (symlink install resolves here): src/de_interfaces/msg.
    path = Path(__file__).resolve().parents[2] / INTERFACE_PACKAGE / 'msg'
    if path.is_dir():
        return path
    msg = f'cannot find the {INTERFACE_PACKAGE} .msg files: source install/setup.bash first'
    raise BagError(msg)


def make_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with every ``de_interfaces`` message registered."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(interface_msg_dir().glob('*.msg')):
        name = f'{INTERFACE_PACKAGE}/msg/{path.stem}'
        types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store


class BagWriter:
    """
    One rosbag2 recording, written message by message from raw CDR bytes.

    :param path: the bag directory to create; it must not exist.
    :param storage: ``mcap`` or ``sqlite3``.
    :param typestore: a typestore that knows every type to be written.
    """

    def __init__(self, path: Path | str, storage: str, typestore: Typestore) -> None:
        if storage not in STORAGES:
            msg = f'storage must be one of {sorted(STORAGES)}, got {storage!r}'
            raise BagError(msg)
        self.path = Path(path)
        if self.path.exists():
            msg = f'{self.path} exists already: choose another bag name or remove it'
            raise BagError(msg)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._typestore = typestore
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.failures = 0
        self.last_error = ''
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register ``topic`` with its type (``pkg/msg/Name``) before writing to it."""
        if topic in self._connections:
            return
        if msgtype not in self._typestore.types:
            msg = f'{topic}: type {msgtype} is unknown to the typestore'
            raise BagError(msg)
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self._typestore)
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> bool:
        """
        Write one serialized message; a failure is counted, not raised.

        :returns: True if the message was written.
        """
        if self.closed:
            return False
        try:
            self._writer.write(self._connections[topic], timestamp_ns, data)
        except Exception as err:  # noqa: BLE001 - keep the recording whatever one write does
            self.failures += 1
            self.last_error = f'{topic}: {type(err).__name__}: {err}'
            return False
        self.counts[topic] += 1
        return True

    def close(self) -> None:
        """Finish the bag (MCAP footer, SQLite commit, metadata.yaml); safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self._writer.close()


def open_bag(path: Path | str) -> AnyReader:
    """
    Open a bag for reading (MCAP or SQLite3); close it with :func:`closing_bag` or ``close()``.

    :raises BagError: the bag is missing, empty, truncated or not a rosbag2 recording.
    """
    path = Path(path)
    if not path.exists():
        msg = f'{path}: no such bag'
        raise BagError(msg)
    if path.is_file():
        path = path.parent
    if not (path / 'metadata.yaml').is_file():
        msg = f'{path}: not a rosbag2 directory (no metadata.yaml; was the recording closed?)'
        raise BagError(msg)
    try:
        reader = AnyReader([path], default_typestore=make_typestore())
        reader.open()
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001 - rosbags raises many types for broken files
        msg = f'{path}: cannot read the bag ({type(err).__name__}: {err})'.replace('\n', ' ')
        raise BagError(msg) from None
    return reader


@contextlib.contextmanager
def closing_bag(path: Path | str) -> Iterator[AnyReader]:
    """Open a bag for reading and close it afterwards."""
    reader = open_bag(path)
    try:
        yield reader
    finally:
        reader.close()
