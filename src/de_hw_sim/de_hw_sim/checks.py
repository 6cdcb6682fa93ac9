"""
The value checks the bench models make of their configurations and block inputs (no ROS here).

One message shape for all of them, naming the owner and the field:
``TubeConfig.thickness must be finite and > 0, got -1.0``. Each check raises the error class
its caller passes (a model's own :class:`de_hw_sim.bench_model.BenchModelError` subclass, or
the block clock's ``LockstepError``), so callers keep catching what they caught.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from de_hw_sim.bench_model import BenchModelError


def _units(unit: str) -> str:
    return f' {unit}' if unit else ''


def require_positive(owner: str, name: str, value, unit: str = '', *,
                     error: type[ValueError] = BenchModelError) -> None:
    """Raise ``error`` unless ``value`` is a finite number > 0.
    ``owner``: the class or object the value belongs to, for the message; ``name``: the field or
    argument; ``unit``: the value's unit, for the message (``'s'``, ``'Hz'``; empty: none)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        msg = f'{owner}.{name} must be finite and > 0{_units(unit)}, got {value!r}'
        raise error(msg)


def require_non_negative(owner: str, name: str, value, unit: str = '', *,
                         error: type[ValueError] = BenchModelError) -> None:
    """Raise ``error`` unless ``value`` is a finite number >= 0 (see :func:`require_positive`)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
        msg = f'{owner}.{name} must be finite and >= 0{_units(unit)}, got {value!r}'
        raise error(msg)


def require_count(owner: str, name: str, value, minimum: int, *,
                  error: type[ValueError] = BenchModelError) -> None:
    """Raise ``error`` unless ``value`` is an integer (not a bool) >= ``minimum``."""
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not (is_int and value >= minimum):
        msg = f'{owner}.{name} must be an integer >= {minimum}, got {value!r}'
        raise error(msg)


def require_type(owner: str, name: str, value, kind: type, *,
                 error: type[ValueError] = BenchModelError) -> None:
    """Raise ``error`` unless ``value`` is a ``kind`` (a nested configuration)."""
    if not isinstance(value, kind):
        msg = f'{owner}.{name} must be a {kind.__name__}, got {value!r}'
        raise error(msg)


def require_positive_fields(config, *, error: type[ValueError] = BenchModelError) -> None:
    """Raise ``error`` naming the first field of the dataclass ``config`` that is not > 0."""
    owner = type(config).__name__
    for field in dataclasses.fields(config):
        require_positive(owner, field.name, getattr(config, field.name), error=error)


def check_block_inputs(model: str, n_samples, load_force: float,
                       load_range: tuple[float, float]) -> None:
    """Raise :class:`BenchModelError` unless a block can be simulated with these inputs.
    ``model``: the model in words, for the message (``'tube'``, ``'stack'``); ``n_samples``: block
    length: an integer >= 1; ``load_force``: the external load, N: finite and within
    ``load_range``; ``load_range``: (lowest, highest) load force the model takes, N."""
    is_int = isinstance(n_samples, (int, np.integer)) and not isinstance(n_samples, bool)
    if not (is_int and n_samples >= 1):
        msg = f'n_samples must be an integer >= 1, got {n_samples!r}'
        raise BenchModelError(msg)
    low, high = load_range
    if not (math.isfinite(load_force) and low <= load_force <= high):
        msg = (f'load_force must be finite and within {low:.4g} .. {high:g} N '
               f'(the {model} model\'s range), got {load_force}')
        raise BenchModelError(msg)
