"""
The Jazzy typestore with the ``de_interfaces`` messages, and their definitions as rosbag2 writes them.

A definition is rosbag2's ``ros2msg`` encoding: the ``.msg`` file as written (its comments, so
the units, kept), then each type it uses after a line of 80 ``=`` and ``MSG: pkg/Name``.
:class:`BagError` is every error of this package: one line for the user.
"""

from __future__ import annotations

from pathlib import Path

from rosbags.interfaces import Nodetype
from rosbags.typesys import get_types_from_msg
from rosbags.typesys import get_typestore
from rosbags.typesys import Stores
from rosbags.typesys.store import Typestore

INTERFACE_PACKAGE = 'de_interfaces'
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


_DELIMITER = '=' * 80 + '\n'


def _msg_file(msgtype: str) -> Path | None:
    """The installed ``.msg`` file of ``pkg/msg/Name`` (None if there is none)."""
    pkg, _, name = msgtype.split('/')
    if pkg == INTERFACE_PACKAGE:
        path = interface_msg_dir() / f'{name}.msg'
        return path if path.is_file() else None
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory(pkg)) / 'msg' / f'{name}.msg'
    except Exception:  # noqa: BLE001 - no ament index, or no such package: none
        return None
    return path if path.is_file() else None


def _dependencies(typestore: Typestore, msgtype: str) -> list[str]:
    """The message types ``msgtype``'s fields name directly, sorted (rosbag2's order)."""
    found = set()
    for _, desc in typestore.fielddefs[msgtype][1]:
        while desc[0] in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            desc = desc[1][0]
        if desc[0] == Nodetype.NAME:
            found.add(desc[1])
    return sorted(found, key=lambda t: t.replace('/msg/', '/'))


def message_definition(typestore: Typestore, msgtype: str) -> str:
    """The ``ros2msg`` definition of ``msgtype`` as rosbag2 writes it (KeyError if unknown)."""
    generated: dict[str, str] = {}

    def text(name: str) -> str:
        path = _msg_file(name)
        if path is not None:
            return path.read_text()
        if not generated:  # rosbags' sections: the type first, then 'MSG: pkg/Name' ones
            head, *rest = typestore.generate_msgdef(msgtype, ros_version=2)[0].split(_DELIMITER)
            generated[msgtype] = head
            for section in rest:
                title, _, body = section.partition('\n')
                pkg, _, short = title.removeprefix('MSG: ').partition('/')
                generated[f'{pkg}/msg/{short}'] = body
        return generated.get(name, '')

    seen: set[str] = set()

    def definition(name: str) -> str:
        result = text(name)
        for dep in _dependencies(typestore, name):
            if dep not in seen:
                seen.add(dep)
                result += '\n' + _DELIMITER + 'MSG: ' + dep.replace('/msg/', '/') + '\n'
                result += definition(dep)
        return result

    return definition(msgtype)


