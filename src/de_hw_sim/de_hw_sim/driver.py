"""
The driver kit: what a bench's hardware (or model) must do, without ROS (docs/DRIVER.md).

A class with the methods of :class:`Driver`, named in the bench's ``driver`` parameter
(``package.module:Class`` or ``file.py:Class``), does the I/O; the node keeps every safety rule
(:mod:`de_hw_sim.bench_step`; our models as :class:`ModelDriver`). A paced driver's ``read_block``
waits for the hardware's clock (real time only). Example: :mod:`de_hw_sim.driver_template`.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import math
from pathlib import Path
from typing import Protocol

import yaml

from de_hw_sim.bench_model import BenchModel
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command

TRUTH_FIELDS = ('displacement', 'strain', 'force', 'capacitance', 'charge', 'energy',
                'voltage_p')


class Driver(Protocol):
    """
    One actuator's drive electronics, block by block. ``rated_voltage`` bounds the terminal, a
    probe included. Optional attributes: ``probe_amplitude`` (V, a probe the driver adds on
    top of the commands: the bench clips them at ``rated_voltage - probe_amplitude``),
    ``rated_energy`` (J), ``transducer``, ``unmeasured`` (:data:`TRUTH_FIELDS` left NaN; default all),
    ``lost_blocks``, ``load_range`` ((min, max) N, with ``set_load(force)``).
    """

    sample_rate: float  # Hz
    rated_voltage: float  # V
    paced: bool

    def open(self) -> None:
        """Connect to the hardware; the output is at the safe command (0 V) afterwards."""
        ...

    def write(self, command: Command) -> None:
        """Apply ``command`` from the next sample read on (zero-order hold)."""
        ...

    def read_block(self, n_samples: int) -> BlockOutput:
        """The next ``n_samples`` terminal voltage and current samples and the truth at the end."""
        ...

    def safe(self) -> None:
        """Put the output to the safe command (0 V) now: watchdog, fault, shutdown."""
        ...

    def close(self) -> None:
        """Release the hardware (after :meth:`safe`)."""
        ...


class ModelDriver:
    """One of our simulated benches (a :class:`BenchModel`) as an unpaced driver."""

    paced = False

    def __init__(self, model: BenchModel, rated_voltage: float) -> None:
        self.model = model
        self.sample_rate = model.sample_rate
        self.rated_voltage = rated_voltage
        self._command = Command()
        self._load = 0.0

    def open(self) -> None:
        """Nothing to connect."""

    def write(self, command: Command) -> None:
        self._command = command

    def set_load(self, force: float) -> None:
        self._load = force

    def read_block(self, n_samples: int) -> BlockOutput:
        return self.model.simulate_block(self._command, n_samples, self._load)

    def safe(self) -> None:
        self._command = Command()

    def close(self) -> None:
        """Nothing to release."""


def driver_options(text: str) -> dict:
    """``driver_options`` as keyword arguments: ``name=value,...`` (values YAML) or JSON."""
    text = text.strip()
    if not text:
        return {}
    if text.startswith('{'):
        try:
            options = json.loads(text)
        except json.JSONDecodeError as err:
            raise BenchModelError(f'driver_options is not a JSON object: {err}') from None
        if not isinstance(options, dict):
            raise BenchModelError(f'driver_options must be a JSON object, got {text!r}')
        return options
    options = {}
    for item in text.split(','):
        name, sep, value = item.partition('=')
        name = name.strip()
        if not sep or not name.isidentifier():
            msg = (f'driver_options: {item!r} is not name=value (give '
                   'name=value,name=value or a JSON object)')
            raise BenchModelError(msg)
        try:
            options[name] = yaml.safe_load(value) if value.strip() else ''
        except yaml.YAMLError:
            options[name] = value
    return options


def load_driver_class(spec: str) -> type:
    """The class ``package.module:Class`` or ``path/to/file.py:Class`` (else BenchModelError)."""
    where, sep, name = spec.rpartition(':')
    if not sep or not where or not name.isidentifier():
        msg = f'driver {spec!r}: give it as package.module:Class or path/to/file.py:Class'
        raise BenchModelError(msg)
    try:
        if where.endswith('.py'):
            path = Path(where).expanduser()
            if not path.is_file():
                raise BenchModelError(f'driver {spec!r}: no file {path}')
            module_spec = importlib.util.spec_from_file_location(path.stem, path)
            module = importlib.util.module_from_spec(module_spec)
            module_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except BenchModelError:
        raise
    except Exception as err:  # a user's module: any error on import is theirs to see in one line
        msg = f'driver {spec!r}: importing {where} failed: {type(err).__name__}: {err}'
        raise BenchModelError(msg) from None
    cls = getattr(module, name, None)
    if not isinstance(cls, type):
        raise BenchModelError(f'driver {spec!r}: {where} has no class {name}')
    return cls


def make_driver(spec: str, *, sample_rate: float, block_size: int, options: dict):
    """A user's driver built with ``options``, checked for what the node relies on."""
    cls = load_driver_class(spec)
    try:
        driver = cls(sample_rate=sample_rate, block_size=block_size, **options)
    except Exception as err:  # the user's constructor: its refusal, in one line
        msg = f'driver {spec}: {cls.__name__}(...) failed: {type(err).__name__}: {err}'
        raise BenchModelError(msg) from None
    missing = [m for m in ('open', 'write', 'read_block', 'safe', 'close')
               if not callable(getattr(driver, m, None))]
    if missing:
        raise BenchModelError(f'driver {spec}: no method {", ".join(missing)}')
    rated = getattr(driver, 'rated_voltage', None)
    if not (isinstance(rated, (int, float)) and math.isfinite(rated) and rated > 0.0):
        msg = f'driver {spec}: rated_voltage must be a finite voltage > 0 V, got {rated!r}'
        raise BenchModelError(msg)
    if not isinstance(getattr(driver, 'paced', None), bool):
        raise BenchModelError(f'driver {spec}: paced must be True or False')
    if getattr(driver, 'sample_rate', sample_rate) != sample_rate:
        msg = (f'driver {spec}: it samples at {driver.sample_rate} Hz, the bench was given '
               f'{sample_rate} Hz (parameter sample_rate)')
        raise BenchModelError(msg)
    unknown = set(getattr(driver, 'unmeasured', TRUTH_FIELDS)) - set(TRUTH_FIELDS)
    if unknown:
        msg = f'driver {spec}: unmeasured names no truth field: {", ".join(sorted(unknown))}'
        raise BenchModelError(msg)
    return driver
