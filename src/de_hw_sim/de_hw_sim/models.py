"""
Which bench model a (transducer, power_stage) pair means, and how to build it (no ROS here).

``rc``/``ideal``: :class:`~de_hw_sim.rc_load.RcLoadBench`; ``tube``/``hva``:
:class:`~de_hw_sim.tube_bench.TubeHvaBench`; ``stack``/``flyback``:
:class:`~de_hw_sim.stack_bench.StackFlybackBench` (mechanics ``free``, ``blocked`` or
``position``). Ratings (:func:`rated_limits`): tube 2 kV, stack 3 kV and 27 mJ (Fig. 4), rc 5 kV; a
bench may lower them, never raise them.
"""

from __future__ import annotations

import dataclasses
import math

from de_node_common.codes import MODE_VOLTAGE
import numpy as np
from numpy.typing import NDArray

from de_hw_sim.bench_model import BenchModel
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.bench_model import BlockOutput
from de_hw_sim.bench_model import Command
from de_hw_sim.bench_model import Truth
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.rc_load import RcLoadBench
from de_hw_sim.rc_load import RcLoadConfig
from de_hw_sim.stack import DriveConfig
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube_bench import TubeHvaBench
from de_hw_sim.tube_bench import TubeHvaBenchConfig

MODEL_PAIRS = (('rc', 'ideal'), ('tube', 'hva'), ('stack', 'flyback'))
RC_RATED_VOLTAGE = 5000.0  # V, the reference load's nominal rating (module doc)


def _unknown_pair(transducer: str, power_stage: str) -> BenchModelError:
    known = ', '.join(f'{t}/{s}' for t, s in MODEL_PAIRS)
    msg = f'transducer/power_stage {transducer}/{power_stage} is not simulated (known: {known})'
    return BenchModelError(msg)


def rated_limits(transducer: str, power_stage: str) -> tuple[float, float | None]:
    """
    The rated terminal voltage magnitude (V, a probe included) and field energy (J, None: not
    rated) of a pair.
    """
    pair = (transducer, power_stage)
    if pair == ('rc', 'ideal'):
        return RC_RATED_VOLTAGE, None
    if pair == ('tube', 'hva'):
        return TubeHvaBenchConfig.rated_voltage, None
    if pair == ('stack', 'flyback'):
        return FlybackConfig.max_voltage, FlybackConfig.max_energy
    raise _unknown_pair(transducer, power_stage)


# Truth fields a bench does not measure (NaN by design): the RC load has no mechanics, the
# paper's tube bench no load cell. Every other field and every sample must be finite.
UNMEASURED_TRUTH = {('rc', 'ideal'): frozenset({'displacement', 'strain', 'force'}),
                    ('tube', 'hva'): frozenset({'force'}),
                    ('stack', 'flyback'): frozenset()}


_TRUTH_FIELDS = tuple(f.name for f in dataclasses.fields(Truth))


def _all_finite(data: NDArray[np.float64]) -> bool:
    """True if every sample is finite (a finite sum of squares says so; else the samples do)."""
    # A NaN or an infinity makes the sum of squares NaN or infinite; only finite samples
    # beyond 1e154 overflow it (numpy warns of the overflow), and those the elementwise test
    # clears. One dot product costs a third of np.isfinite(...).all() on a short block.
    return math.isfinite(data.dot(data)) or bool(np.isfinite(data).all())


def non_finite(out: BlockOutput, unmeasured: frozenset[str] = frozenset()) -> list[str]:
    """
    The names of what in a block is not finite (``voltage``, ``current``, ``truth.<field>``),
    ``unmeasured`` truth fields excepted; empty when the block may be published.
    """
    bad = [name for name, data in (('voltage', out.voltage), ('current', out.current))
           if not _all_finite(data)]
    truth = out.truth
    bad += [f'truth.{name}' for name in _TRUTH_FIELDS
            if name not in unmeasured and not math.isfinite(getattr(truth, name))]
    return bad


def command_limit(rated_voltage: float, probe_amplitude: float) -> float:
    """
    The largest VOLTAGE command magnitude that keeps the terminal within ``rated_voltage``
    with a probe of ``probe_amplitude`` riding on top (BenchModelError: none does).
    """
    limit = rated_voltage - probe_amplitude
    if not limit > 0.0:
        msg = (f'rated_voltage {rated_voltage:g} V leaves no command room above the '
               f'{probe_amplitude:g} V probe: the rating bounds the terminal, the probe included')
        raise BenchModelError(msg)
    return limit


def clip_to_rating(command: Command, limit: float) -> tuple[Command, bool]:
    """(command, clipped): a VOLTAGE clipped to +-``limit`` V; POWER passes (cut-off)."""
    if command.mode != MODE_VOLTAGE or abs(command.voltage) <= limit:
        return command, False
    clipped = math.copysign(limit, command.voltage)
    return dataclasses.replace(command, voltage=clipped), True


@dataclasses.dataclass(frozen=True)
class ModelOptions:
    """The model settings the bench node exposes as parameters (docs/NODES.md, ``bench``)."""

    rc_resistance: float = 1.0e6  # ohm, RC load series resistance
    rc_capacitance: float = 1.0e-9  # F
    probe_frequency: float = 32.0  # Hz, tube/HVA probing sine
    probe_amplitude: float = 100.0  # V (0: no probe)
    initial_voltage: float = 0.0  # V, stack/flyback C_p at t = 0 (at rest at its strain)
    mechanics: str = 'free'  # stack/flyback: free, blocked or position (others: free only)
    blocked_strain: float = 0.0  # 1, mechanics blocked: the strain held
    drive_step_times: tuple[float, ...] = (0.0,)  # s, mechanics position (the first 0)
    drive_step_strains: tuple[float, ...] = (0.0,)  # 1, the reference from each step time on
    drive_time_constant: float = 1.0e-3  # s, the drive's critically damped response
    current_sampling: str = 'instantaneous'  # tube/HVA monitor: instantaneous or mean
    tube_set_modulus: float = TubeConfig.set_modulus  # Pa, mu_set
    tube_creep_modulus: float = TubeConfig.creep_modulus  # Pa, k_c
    tube_axial_viscosity: float = TubeConfig.axial_viscosity  # Pa s, eta_1
    tube_hoop_viscosity: float = TubeConfig.hoop_viscosity  # Pa s, eta_2
    rated_voltage: float | None = None  # V, > 0, at most the pair's (None: the pair's)
    rated_energy: float | None = None  # J, stack/flyback, > 0, at most 27 mJ (None: 27 mJ)


def make_bench_model(transducer: str, power_stage: str, *, sample_rate: float, seed: int,
                     options: ModelOptions) -> BenchModel:
    """The model of a pair (BenchModelError: the pair is not simulated, a setting out of range)."""
    pair = (transducer, power_stage)
    voltage, energy = rated_limits(transducer, power_stage)
    for name, value, limit in (('rated_voltage', options.rated_voltage, voltage),
                               ('rated_energy', options.rated_energy, energy)):
        if value is None:
            continue
        if limit is None:
            msg = f'{name} is rated for stack/flyback only, not {transducer}/{power_stage}'
            raise BenchModelError(msg)
        if not (math.isfinite(value) and 0.0 < value <= limit):
            msg = (f'{name} must be > 0 and at most the {transducer}/{power_stage} rating '
                   f'{limit:g}, got {value}')
            raise BenchModelError(msg)
    if options.mechanics != 'free' and pair != ('stack', 'flyback'):
        msg = (f'mechanics {options.mechanics!r} is simulated for stack/flyback only, not '
               f'{transducer}/{power_stage}')
        raise BenchModelError(msg)
    if pair == ('rc', 'ideal'):
        return RcLoadBench(RcLoadConfig(resistance=options.rc_resistance,
                                        capacitance=options.rc_capacitance,
                                        sample_rate=sample_rate))
    if pair == ('tube', 'hva'):
        return TubeHvaBench(TubeHvaBenchConfig(
            sample_rate=sample_rate, probe_frequency=options.probe_frequency,
            probe_amplitude=options.probe_amplitude, seed=seed,
            current_sampling=options.current_sampling,
            rated_voltage=voltage if options.rated_voltage is None else options.rated_voltage,
            tube=TubeConfig(set_modulus=options.tube_set_modulus,
                            creep_modulus=options.tube_creep_modulus,
                            axial_viscosity=options.tube_axial_viscosity,
                            hoop_viscosity=options.tube_hoop_viscosity)))
    if pair == ('stack', 'flyback'):
        if options.mechanics == 'blocked':
            drive = DriveConfig(step_times=(0.0,), step_strains=(options.blocked_strain,),
                                time_constant=options.drive_time_constant)
        else:
            drive = DriveConfig(step_times=tuple(options.drive_step_times),
                                step_strains=tuple(options.drive_step_strains),
                                time_constant=options.drive_time_constant)
        flyback = FlybackConfig(
            max_voltage=voltage if options.rated_voltage is None else options.rated_voltage,
            max_energy=energy if options.rated_energy is None else options.rated_energy)
        # here, not at import: the stack bench loads numba, which the other benches do not need
        from de_hw_sim.stack_bench import StackFlybackBench
        from de_hw_sim.stack_bench import StackFlybackBenchConfig

        return StackFlybackBench(StackFlybackBenchConfig(
            sample_rate=sample_rate, seed=seed, initial_voltage=options.initial_voltage,
            mechanics=options.mechanics, drive=drive, flyback=flyback))
    raise _unknown_pair(transducer, power_stage)
