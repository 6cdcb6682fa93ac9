"""
A reader of a topic that takes each message with its publisher's GID, and node-name checks.

rclpy 7.1 (Jazzy) passes no publisher GID to a callback; :class:`PublisherTaggedReader` takes
it from rcl through ctypes on Jazzy's layouts, checked at run time. Notes: docs/RUNNING.md.
"""

from __future__ import annotations

import ctypes
import ctypes.util

from rclpy.exceptions import NameValidationException
from rclpy.node import Node
from rclpy.type_support import check_for_type_support
from rclpy.validate_namespace import validate_namespace
from rclpy.validate_node_name import validate_node_name


class _RclSubscription(ctypes.Structure):
    _fields_ = [('impl', ctypes.c_void_p)]


class _SubscriptionOptions(ctypes.Structure):
    # rcl_subscription_options_t: the head of its rmw_qos_profile_t, then the rest as bytes
    # (Jazzy's struct is 160 bytes, depth at 8, reliability at 16, durability at 20, checked
    # with the C headers; 512 leave room for a by-value return of a larger one).
    _fields_ = [('history', ctypes.c_int), ('depth', ctypes.c_size_t),
                ('reliability', ctypes.c_int), ('durability', ctypes.c_int),
                ('rest', ctypes.c_uint8 * 488)]


class _Allocator(ctypes.Structure):
    _fields_ = [('functions', ctypes.c_void_p * 4), ('state', ctypes.c_void_p)]


class _SerializedMessage(ctypes.Structure):  # rcutils_uint8_array_t
    _fields_ = [('buffer', ctypes.POINTER(ctypes.c_uint8)), ('buffer_length', ctypes.c_size_t),
                ('buffer_capacity', ctypes.c_size_t), ('allocator', _Allocator)]


class _Gid(ctypes.Structure):  # rmw_gid_t, RMW_GID_STORAGE_SIZE 16 since Iron
    _fields_ = [('implementation_identifier', ctypes.c_void_p), ('data', ctypes.c_uint8 * 16)]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [('source_timestamp', ctypes.c_int64), ('received_timestamp', ctypes.c_int64),
                ('publication_sequence_number', ctypes.c_uint64),
                ('reception_sequence_number', ctypes.c_uint64),
                ('publisher_gid', _Gid), ('from_intra_process', ctypes.c_bool)]


_RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
# rmw_qos_profile_default, what rcl_subscription_get_default_options() must read back as
# (KEEP_LAST, 10, RELIABLE, VOLATILE): the check that the struct layout above is Jazzy's.
_DEFAULT_QOS = (1, 10, 1, 2)


def _loaded_library(name: str) -> ctypes.CDLL:
    """``lib<name>.so`` as this process loaded it (rclpy's copy), else the linker's choice."""
    suffix = f'/lib{name}.so'
    try:
        with open('/proc/self/maps') as maps:
            for line in maps:
                path = line.rstrip('\n').split(maxsplit=5)[-1]
                if path.endswith(suffix):
                    return ctypes.CDLL(path)
    except OSError:
        pass
    return ctypes.CDLL(ctypes.util.find_library(name) or f'lib{name}.so')


class PublisherTaggedReader:
    """
    A second rcl subscription of ``topic`` (keep-last ``depth``, reliable) that takes GIDs.

    No callback (the node's raw subscription wakes it); Jazzy's layouts checked: a mismatch is
    an ``OSError``, never a wrong GID.
    """

    def __init__(self, node: Node, topic: str, msg_type, depth: int = 100) -> None:
        rcl = _loaded_library('rcl')
        rcutils = _loaded_library('rcutils')
        rcl.rcl_get_zero_initialized_subscription.restype = _RclSubscription
        rcl.rcl_subscription_get_default_options.restype = _SubscriptionOptions
        rcl.rcl_subscription_init.argtypes = [
            ctypes.POINTER(_RclSubscription), ctypes.c_void_p, ctypes.c_void_p, ctypes.c_char_p,
            ctypes.POINTER(_SubscriptionOptions)]
        rcl.rcl_subscription_init.restype = ctypes.c_int
        rcl.rcl_subscription_fini.argtypes = [ctypes.POINTER(_RclSubscription), ctypes.c_void_p]
        rcl.rcl_subscription_fini.restype = ctypes.c_int
        rcl.rcl_subscription_get_rmw_handle.argtypes = [ctypes.POINTER(_RclSubscription)]
        rcl.rcl_subscription_get_rmw_handle.restype = ctypes.c_void_p
        rcl.rcl_take_serialized_message.argtypes = [
            ctypes.POINTER(_RclSubscription), ctypes.POINTER(_SerializedMessage),
            ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [
            ctypes.POINTER(_SerializedMessage), ctypes.c_size_t, ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_init.restype = ctypes.c_int
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
        rcutils.rcutils_uint8_array_fini.restype = ctypes.c_int
        rcutils.rcutils_reset_error.restype = None
        self._rcl, self._rcutils = rcl, rcutils
        options = rcl.rcl_subscription_get_default_options()
        qos = (options.history, options.depth, options.reliability, options.durability)
        if qos != _DEFAULT_QOS:
            msg = f'rcl_subscription_options_t reads back as {qos}, not {_DEFAULT_QOS}'
            raise OSError(msg)
        options.depth = depth
        check_for_type_support(msg_type)
        capsule = type(msg_type)._TYPE_SUPPORT
        get_name = ctypes.pythonapi.PyCapsule_GetName
        get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        get_pointer = ctypes.pythonapi.PyCapsule_GetPointer
        get_pointer.restype = ctypes.c_void_p
        get_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        type_support = get_pointer(capsule, get_name(capsule))
        self._node = node
        self._info = _MessageInfo()
        self._message = _SerializedMessage()
        allocator = rcutils.rcutils_get_default_allocator()
        if rcutils.rcutils_uint8_array_init(ctypes.byref(self._message), 256,
                                            ctypes.byref(allocator)) != 0:
            rcutils.rcutils_reset_error()
            raise OSError('rcutils_uint8_array_init failed')
        self._sub = rcl.rcl_get_zero_initialized_subscription()
        with node.handle:
            ret = rcl.rcl_subscription_init(ctypes.byref(self._sub), node.handle.pointer,
                                            type_support, topic.encode(), ctypes.byref(options))
        if ret != 0:
            rcutils.rcutils_reset_error()
            rcutils.rcutils_uint8_array_fini(ctypes.byref(self._message))
            self._sub = None
            msg = f'rcl_subscription_init returned {ret}'
            raise OSError(msg)
        rmw_handle = rcl.rcl_subscription_get_rmw_handle(ctypes.byref(self._sub))
        # rmw_subscription_t starts with its implementation identifier (a const char *)
        self._identifier = ctypes.cast(rmw_handle, ctypes.POINTER(ctypes.c_void_p))[0]

    def take(self) -> list[tuple[bytes, bytes]]:
        """Every message waiting, oldest first: (16-byte GID, serialized)."""
        out = []
        if self._sub is None:
            return out
        info = self._info
        while True:
            ret = self._rcl.rcl_take_serialized_message(
                ctypes.byref(self._sub), ctypes.byref(self._message), ctypes.byref(info), None)
            if ret == _RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                return out
            if ret != 0:
                self._rcutils.rcutils_reset_error()
                msg = f'rcl_take_serialized_message returned {ret}'
                raise OSError(msg)
            if info.publisher_gid.implementation_identifier != self._identifier:
                msg = 'rmw_message_info_t does not have the layout this reader expects'
                raise OSError(msg)
            out.append((bytes(info.publisher_gid.data),
                        ctypes.string_at(self._message.buffer, self._message.buffer_length)))

    def close(self) -> None:
        """Finalise the subscription (before the node is destroyed); idempotent."""
        if self._sub is None:
            return
        with self._node.handle:
            self._rcl.rcl_subscription_fini(ctypes.byref(self._sub), self._node.handle.pointer)
        self._rcutils.rcutils_uint8_array_fini(ctypes.byref(self._message))
        self._sub = None


def qualified_node_name(name: str, namespace: str, parameter: str = 'commander') -> str:
    """``name`` fully qualified (relative in ``namespace``); ValueError names ``parameter``."""
    head, _, base = name.rpartition('/')
    if name.startswith('/'):
        space = head or '/'
    else:
        space = namespace.rstrip('/') + ('/' + head if head else '') or '/'
    try:
        validate_namespace(space)
        validate_node_name(base)
    except NameValidationException as err:  # a multi-line message: its first line
        msg = f'{parameter} {name!r} is not a node name ({str(err).splitlines()[0]})'
        raise ValueError(msg) from None
    return space.rstrip('/') + '/' + base
