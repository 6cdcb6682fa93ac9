"""
The benchmark's table: one row per measurement beside its same-run baseline, and the machine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
from pathlib import Path
import platform


@dataclasses.dataclass
class Row:
    """
    One line of the table: ``name`` (stable, for tools), ``value`` in ``unit``, the same-run
    ``baseline`` (what it is: ``baseline_name``), ``ratio`` value / baseline (None where it means
    nothing, 0 / 0), ``target`` as text ('' none), ``ok`` whether it is met (None without one),
    and a ``note``.
    """

    name: str
    value: float
    unit: str
    baseline: float
    baseline_name: str
    ratio: float | None
    target: str = ''
    ok: bool | None = None
    note: str = ''


def _ratio(value: float, baseline: float) -> float | None:
    if baseline == 0.0 or not (math.isfinite(value) and math.isfinite(baseline)):
        return None
    return value / baseline


def row(name: str, value: float, unit: str, baseline: float, baseline_name: str, *,
         low: float | None = None, on: str = 'value', high: float | None = None,
         note: str = '') -> Row:
    """A row; ``low``/``high`` bound ``on`` (``value`` or ``ratio``) for the target check."""
    ratio = _ratio(value, baseline)
    target, ok = '', None
    subject = value if on == 'value' else ratio
    label = '' if on == 'value' else 'ratio '
    if low is not None:
        target = f'{label}>= {low:g}'
        ok = subject is not None and subject >= low
    if high is not None:
        target = f'{label}<= {high:g}'
        ok = subject is not None and subject <= high
    return Row(name, float(value), unit, float(baseline), baseline_name, ratio, target, ok,
               note)




def _fmt(x: float | None) -> str:
    if x is None:
        return '-'
    return f'{x:.4g}'


def format_table(rows: list[Row]) -> str:
    """The table: value, same-run baseline, ratio, target and whether it is met."""
    w = max(len(r.name) for r in rows) + 2
    wb = max(len(r.baseline_name) for r in rows) + 2
    head = (f'{"measurement":<{w}}{"value":>11}  {"unit":<22}{"baseline":>11}  '
            f'{"baseline is":<{wb}}{"ratio":>9}  {"target":<14}ok')
    lines = [head, '-' * len(head)]
    for r in rows:
        ok = '' if r.ok is None else ('yes' if r.ok else 'NO')
        lines.append(f'{r.name:<{w}}{_fmt(r.value):>11}  {r.unit:<22}{_fmt(r.baseline):>11}  '
                     f'{r.baseline_name:<{wb}}{_fmt(r.ratio):>9}  {r.target:<14}{ok}')
    notes = [f'  {r.name}: {r.note}' for r in rows if r.note]
    return '\n'.join(lines + (['notes:'] + notes if notes else []))


def machine() -> dict:
    """nproc, CPU model, Python, platform."""
    model = platform.processor() or ''
    with contextlib.suppress(OSError):
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    return {'nproc': os.cpu_count(), 'cpu': model, 'python': platform.python_version(),
            'platform': platform.platform(),
            'executor': os.environ.get('DE_EXECUTOR', 'events'),
            'ros_domain_id': os.environ.get('ROS_DOMAIN_ID', '')}
