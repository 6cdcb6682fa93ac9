"""
Parameter descriptors with units and ranges, shared by every node.

Descriptors carry the unit in the description and the range rclpy enforces (a value out of
range is refused at declaration, which ``run_node`` reports as a refusal to start, and on a
live change with the range in the reason). Choice-valued string parameters are checked by
:func:`check_choice` because rclpy has no string ranges.
"""

from __future__ import annotations

from rcl_interfaces.msg import FloatingPointRange
from rcl_interfaces.msg import IntegerRange
from rcl_interfaces.msg import ParameterDescriptor


class NodeParameterError(ValueError):
    """A node parameter has a value the node cannot run with; the message names it."""


def float_param(description: str, low: float, high: float, *,
                read_only: bool = True) -> ParameterDescriptor:
    """A float parameter in [low, high]; put the unit in ``description``."""
    return ParameterDescriptor(
        description=description, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=float(low), to_value=float(high))])


def int_param(description: str, low: int, high: int, *,
              read_only: bool = True) -> ParameterDescriptor:
    """An integer parameter in [low, high]."""
    return ParameterDescriptor(
        description=description, read_only=read_only,
        integer_range=[IntegerRange(from_value=int(low), to_value=int(high), step=1)])


def text_param(description: str, *, read_only: bool = True) -> ParameterDescriptor:
    """A string or list parameter (checked by the node)."""
    return ParameterDescriptor(description=description, read_only=read_only)


def bool_param(description: str, *, read_only: bool = True) -> ParameterDescriptor:
    """A boolean parameter; say in ``description`` what true and false do."""
    return ParameterDescriptor(description=description, read_only=read_only)


def check_choice(name: str, value: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise naming the parameter."""
    if value not in choices:
        msg = f'parameter {name} must be one of {", ".join(choices)}, got {value!r}'
        raise NodeParameterError(msg)
    return value


def declare_stamp_guard(node, max_step: float, what: str, blocks: str) -> None:
    """
    Declare the :class:`~de_node_common.stamp_guard.StampGuard` settings ``max_stamp_step``
    (default ``max_step`` s) and ``stamp_resync_count`` of the input ``what``; ``blocks``: the
    expected block periods, for the description.
    """
    node.declare_parameter('max_stamp_step', max_step, float_param(
        f'largest advance of a {what} stamp over the last accepted one, s; further ahead, '
        f'repeated or back: refused and counted (must exceed the block period plus any gap; '
        f'{blocks} blocks)', 1e-6, 3600.0))
    node.declare_parameter('stamp_resync_count', 3, int_param(
        f'refused {what} stamps in a row, consistent with each other, that are accepted as a '
        'new time base (a restarted bench)', 2, 1000))
