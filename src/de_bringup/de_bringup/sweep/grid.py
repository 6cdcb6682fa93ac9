"""
The tasks of a sweep: every combination of the swept parameters' values, for each seed.

A parameter is ``NODE:NAME=V1,V2,...`` (``32`` an int, ``0.5`` or ``1e9`` a float, other
values YAML scalars: ``estimate`` a string, ``true`` a bool); seeds are ``0-9`` or ``0,3,7``.
A task's key names its values and seed, so a rerun finds the tasks already done.
"""

from __future__ import annotations

from dataclasses import dataclass
import itertools
import re

import yaml

MAX_TASKS = 10_000


class GridError(ValueError):
    """A parameter or seed list that does not describe a sweep."""


@dataclass(frozen=True)
class Swept:
    """One swept parameter: the node, the parameter, its values."""

    node: str
    name: str
    values: tuple

    @property
    def label(self) -> str:
        return f'{self.node}:{self.name}'


@dataclass(frozen=True)
class Task:
    """One run of the sweep: a value of each swept parameter and a seed."""

    values: tuple  # (Swept.label, value) pairs, in the order of the sweep's parameters
    seed: int | None

    @property
    def key(self) -> str:
        parts = [f'{label.replace(":", "-")}={value}' for label, value in self.values]
        parts.append('seed=default' if self.seed is None else f'seed={self.seed}')
        return re.sub(r'[^A-Za-z0-9_.=+-]', '_', '__'.join(parts))

    def overrides(self) -> dict[str, dict]:
        """node -> {parameter: value}."""
        out: dict[str, dict] = {}
        for label, value in self.values:
            node, _, name = label.partition(':')
            out.setdefault(node, {})[name] = value
        return out


def parse_set(text: str) -> Swept:
    """``NODE:NAME=V1,V2`` as a :class:`Swept` (:class:`GridError` naming what is wrong)."""
    target, sep, values = text.partition('=')
    node, colon, name = target.partition(':')
    if not sep or not colon or not node or not name:
        raise GridError(f'--set {text!r}: expected NODE:PARAMETER=V1,V2,...')
    parsed = []
    for raw in values.split(','):
        if not raw.strip():
            raise GridError(f'--set {text!r}: an empty value')
        value = _number(raw)
        if value is None:
            try:
                value = yaml.safe_load(raw)
            except yaml.YAMLError as err:
                raise GridError(f'--set {text!r}: {raw!r} is not a value: {err}') from None
        if not isinstance(value, (bool, int, float, str)):
            raise GridError(f'--set {text!r}: {raw!r} is not a scalar')
        parsed.append(value)
    return Swept(node, name, tuple(parsed))


def _number(raw: str) -> int | float | None:
    """``raw`` as an int or a float (``1e9`` too, which YAML 1.1 reads as a string), or None."""
    for kind in (int, float):
        try:
            return kind(raw)
        except ValueError:
            pass
    return None


def parse_seeds(text: str | None) -> list[int | None]:
    """``0-9`` or ``0,3,7`` as seeds; None (the scenario's own seed) when not given."""
    if text is None:
        return [None]
    seeds: list[int] = []
    for part in text.split(','):
        lo, dash, hi = part.strip().partition('-')
        try:
            seeds += list(range(int(lo), int(hi) + 1)) if dash else [int(lo)]
        except ValueError:
            raise GridError(f'--seeds {text!r}: expected 0-9 or 0,3,7') from None
    if not seeds or min(seeds) < 0:
        raise GridError(f'--seeds {text!r}: seeds are integers >= 0')
    return list(dict.fromkeys(seeds))


def tasks(swept: list[Swept], seeds: list[int | None]) -> list[Task]:
    """Every combination of the values (the first parameter outermost), for each seed."""
    labels = [s.label for s in swept]
    if len(set(labels)) != len(labels):
        raise GridError(f'a parameter is swept twice: {", ".join(labels)}')
    combos = list(itertools.product(*(s.values for s in swept)))
    out = [Task(tuple(zip(labels, combo)), seed) for combo in combos for seed in seeds]
    if len(out) > MAX_TASKS:
        raise GridError(f'{len(out)} tasks: more than {MAX_TASKS}; sweep fewer values')
    return out
