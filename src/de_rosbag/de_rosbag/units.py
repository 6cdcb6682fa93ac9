"""
Units of message fields, read from the comments of the ``.msg`` files (no rclpy here).

A field's unit is the first word of its comment that is an SI unit expression (``# m, laser`` ->
``m``; ``# 1``: dimensionless), one per enumeration value where the comment lists them (``# m, 1,
V, N or J``); else the topic's (``voltage`` V, ``current`` A, ``load`` N); a ``Time`` is in s.
"""

from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field
from pathlib import Path
import re

# SI symbols (and the ones the interface files use: ohm, the dimensionless 1), with prefixes.
_SYMBOLS = ('m', 's', 'g', 'A', 'K', 'mol', 'cd', 'Hz', 'N', 'Pa', 'J', 'W', 'C', 'V', 'F',
            'ohm', 'Ω', 'S', 'Wb', 'T', 'H', 'rad', 'sr', 'min', 'h', '1')
_PREFIXES = 'yzafpnuµmcdhkMGTPEZY'
_NAMES = '|'.join(sorted(_SYMBOLS[:-1], key=len, reverse=True))
_FACTOR = re.compile(rf'(?:[{_PREFIXES}]?(?:{_NAMES})|1)(?:\^?-?[0-9])?')
_UNIT = re.compile(rf'{_FACTOR.pattern}(?:[/*·.]{_FACTOR.pattern})*')
_ALTERNATIVES = re.compile(rf'^({_UNIT.pattern})((?:, *{_UNIT.pattern})*) +or +'
                           rf'({_UNIT.pattern})$')
_FIELD = re.compile(r'^\s*([A-Za-z][\w/]*(?:\[[0-9<=]*\])?)\s+([A-Za-z]\w*)\s*(?:#(.*))?$')
_CONSTANT = re.compile(r'^\s*([A-Za-z][\w/]*)\s+([A-Z][A-Z0-9_]*)\s*=\s*([^#]+?)\s*(?:#.*)?$')

# The design's topic table: units of fields whose message type does not carry one.
TOPIC_UNITS = {('voltage', 'data'): 'V', ('current', 'data'): 'A', ('load', 'data'): 'N'}
TIME_TYPES = ('builtin_interfaces/Time', 'builtin_interfaces/msg/Time')


def is_unit(text: str) -> bool:
    """Whether ``text`` is one SI unit expression (``m``, ``1/s``, ``ohm``, ``kg*m^2``)."""
    return _UNIT.fullmatch(text.strip()) is not None


def unit_of_comment(comment: str) -> str | tuple[str, ...] | None:
    """
    The unit a field comment states: its first comma-separated part that is a unit expression, a
    tuple for ``a, b, ... or z`` (one per enumeration value), or None.
    """
    text = re.sub(r'\([^)]*\)', ' ', comment).strip()
    alternatives = _ALTERNATIVES.match(text)
    if alternatives:
        middle = [p.strip() for p in alternatives.group(2).split(',') if p.strip()]
        return (alternatives.group(1), *middle, alternatives.group(3))
    for part in text.split(','):
        if is_unit(part):
            return part.strip()
    return None


@dataclass(frozen=True)
class MessageUnits:
    """
    The units of one message type's fields, as its ``.msg`` file states them: ``units`` (a unit or
    a tuple per enumeration value), ``types``, ``enum_field`` and ``enum_values`` (in declaration
    order).
    """

    units: dict[str, str | tuple[str, ...] | None] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    enum_field: str | None = None
    enum_values: tuple[int, ...] = ()


def parse_msg(text: str) -> MessageUnits:
    """The field units of one ``.msg`` text (its first section, before any ``===``)."""
    units: dict[str, str | tuple[str, ...] | None] = {}
    types: dict[str, str] = {}
    constants: list[tuple[str, int]] = []
    for line in text.split('\n=====')[0].splitlines():
        constant = _CONSTANT.match(line)
        if constant:
            try:
                constants.append((constant.group(1), int(constant.group(3), 0)))
            except ValueError:
                pass
            continue
        match = _FIELD.match(line)
        if match is None:
            continue
        ftype, name, comment = match.groups()
        types[name] = ftype
        units[name] = unit_of_comment(comment) if comment else None
    enum_field, enum_values = None, ()
    if constants:
        ctype = constants[0][0]
        candidates = [n for n, t in types.items() if t == ctype]
        if len(candidates) == 1 and all(t == ctype for t, _ in constants):
            enum_field, enum_values = candidates[0], tuple(v for _, v in constants)
    for name, unit in units.items():  # alternatives that do not fit the enumeration: unknown
        if isinstance(unit, tuple) and len(unit) != len(enum_values):
            units[name] = None
    return MessageUnits(units, types, enum_field, enum_values)


def load_units(msg_dir: Path | str, package: str = 'de_interfaces') -> dict[str, MessageUnits]:
    """The field units of every ``.msg`` file of ``package`` in ``msg_dir``, by ``package/msg/Name``."""
    return {f'{package}/msg/{path.stem}': parse_msg(path.read_text())
            for path in sorted(Path(msg_dir).glob('*.msg'))}


def field_unit(table: dict[str, MessageUnits], msgtype: str, dotted: str,
               topic: str = '') -> str | tuple[str, ...] | None:
    """The unit of ``dotted`` of ``msgtype`` on ``topic`` (None; a tuple: :func:`resolve_unit`)."""
    head, _, rest = dotted.partition('.')
    info = table.get(msgtype)
    if head == 'header' and rest in ('stamp', 'stamp.sec', 'stamp.nanosec'):
        return 's'  # exported as seconds
    if info is not None and rest and info.types.get(head) in TIME_TYPES:
        return 's'
    unit = info.units.get(dotted) if info is not None else None
    if unit is None:
        unit = TOPIC_UNITS.get((topic.rstrip('/').rsplit('/', 1)[-1], dotted))
    return unit


def resolve_unit(table: dict[str, MessageUnits], msgtype: str, unit, selectors) -> str | None:
    """The unit the enumeration ``selectors`` all select, else those joined by ``' or '``."""
    if not isinstance(unit, tuple):
        return unit
    by_value = dict(zip(table[msgtype].enum_values, unit))
    found = []
    for value in selectors:
        u = by_value.get(int(value), '?')
        if u not in found:
            found.append(u)
    return ' or '.join(found) if found else None


def enum_field(table: dict[str, MessageUnits], msgtype: str) -> str | None:
    """The enumeration field that selects per-message units of ``msgtype``, if any."""
    info = table.get(msgtype)
    return info.enum_field if info is not None else None
