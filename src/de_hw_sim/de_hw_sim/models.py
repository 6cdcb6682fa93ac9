"""
Which bench model a (transducer, power_stage) pair means, and how to build it (no ROS here).

- ``rc`` / ``ideal``: :class:`~de_hw_sim.rc_load.RcLoadBench`, the frame tests' reference load;
- ``tube`` / ``hva``: :class:`~de_hw_sim.tube_bench.TubeHvaBench`, 000_5ecb031110125d4a.txt;
- ``stack`` / ``flyback``: :class:`~de_hw_sim.stack_bench.StackFlybackBench`,
  001_ecc4d4a109eb0710.txt, with its mechanics: ``free`` (the ``load`` force acts),
  ``blocked`` (held at ``blocked_strain``, Fig. 8 / 13) or ``position`` (the drive steps
  through ``drive_step_strains`` at ``drive_step_times``, Fig. 14); the strain held by a
  critically damped drive of time constant ``drive_time_constant``
  (:class:`~de_hw_sim.stack.DriveConfig`).

Ratings (:func:`rated_limits`, issue 11): each pair's actuator has a rated command voltage
(magnitude) and, for the stack, a rated field energy; the ``bench`` node declares them as
read-only parameters (``rated_voltage``, ``rated_energy``), which may lower them, never raise
them, and clips a VOLTAGE command beyond the voltage (:func:`clip_to_rating`). Tube/HVA: 2 kV,
the paper's 0-2 kV actuation (000, Sec. III-B/C; the HVA itself reaches +-5 kV).
Stack/flyback: the converter's cut-off, 3 kV and U_c,diel,max = 27 mJ (001, Fig. 4;
:mod:`de_hw_sim.flyback`), which the ratings set (a lowered rating lowers the cut-off and the
over-voltage protection with it). RC/ideal: 5 kV, a nominal rating for the reference load
(the HVA class's range; it has no energy rating).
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
    The rated command voltage magnitude (V) and field energy (J, None: not rated) of a pair.

    :raises BenchModelError: the pair is not simulated.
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
    What in a simulated block is not finite: ``voltage``, ``current`` or ``truth.<field>``.

    :param unmeasured: truth fields allowed to be NaN (:data:`UNMEASURED_TRUTH`).
    :returns: the names of the offending signals, empty when the block may be published.
    """
    bad = [name for name, data in (('voltage', out.voltage), ('current', out.current))
           if not _all_finite(data)]
    truth = out.truth
    bad += [f'truth.{name}' for name in _TRUTH_FIELDS
            if name not in unmeasured and not math.isfinite(getattr(truth, name))]
    return bad


def clip_to_rating(command: Command, rated_voltage: float) -> tuple[Command, bool]:
    """
    A VOLTAGE command with its voltage clipped to +-``rated_voltage``, V.

    :returns: the command to apply, and True if it was clipped (POWER commands pass as they
        are: the power stage's cut-off bounds them).
    """
    if command.mode != MODE_VOLTAGE or abs(command.voltage) <= rated_voltage:
        return command, False
    clipped = math.copysign(rated_voltage, command.voltage)
    return dataclasses.replace(command, voltage=clipped), True


@dataclasses.dataclass(frozen=True)
class ModelOptions:
    """
    The model settings the bench node exposes as parameters.

    :param rc_resistance: RC load series resistance, ohm.
    :param rc_capacitance: RC load capacitance, F.
    :param probe_frequency: tube/HVA probing sine frequency, Hz.
    :param probe_amplitude: tube/HVA probing sine amplitude, V (0: no probe).
    :param initial_voltage: stack/flyback voltage of C_p at t = 0, V (at rest at its strain).
    :param mechanics: stack/flyback: ``free``, ``blocked`` or ``position`` (the other pairs
        take only ``free``).
    :param blocked_strain: stack/flyback, mechanics ``blocked``: the strain held, 1.
    :param drive_step_times: stack/flyback, mechanics ``position``: times of the strain
        reference steps, s (the first 0: the initial strain).
    :param drive_step_strains: the strain reference from each step time on, 1.
    :param drive_time_constant: time constant of the drive's critically damped response, s.
    :param current_sampling: tube/HVA current monitor: ``instantaneous`` (default, the HVA
        monitor sampled at the sample instants) or ``mean`` (each sample the mean current over
        its interval: charge-conserving, as an integrating ADC).
    :param tube_set_modulus: tube mu_set, Pa (:class:`de_hw_sim.tube.TubeConfig`).
    :param tube_creep_modulus: tube k_c of the axial creep branch, Pa.
    :param tube_axial_viscosity: tube eta_1, Pa s.
    :param tube_hoop_viscosity: tube eta_2, Pa s.
    :param rated_voltage: the actuator's rated command voltage, V, > 0 and at most the pair's
        (:func:`rated_limits`); None: the pair's.
    :param rated_energy: stack/flyback: the rated field energy, J, > 0 and at most the pair's
        27 mJ; None: the pair's.
    """

    rc_resistance: float = 1.0e6
    rc_capacitance: float = 1.0e-9
    probe_frequency: float = 32.0
    probe_amplitude: float = 100.0
    initial_voltage: float = 0.0
    mechanics: str = 'free'
    blocked_strain: float = 0.0
    drive_step_times: tuple[float, ...] = (0.0,)
    drive_step_strains: tuple[float, ...] = (0.0,)
    drive_time_constant: float = 1.0e-3
    current_sampling: str = 'instantaneous'
    tube_set_modulus: float = TubeConfig.set_modulus
    tube_creep_modulus: float = TubeConfig.creep_modulus
    tube_axial_viscosity: float = TubeConfig.axial_viscosity
    tube_hoop_viscosity: float = TubeConfig.hoop_viscosity
    rated_voltage: float | None = None
    rated_energy: float | None = None


def make_bench_model(transducer: str, power_stage: str, *, sample_rate: float, seed: int,
                     options: ModelOptions) -> BenchModel:
    """
    Build the model of a (transducer, power_stage) pair.

    :raises BenchModelError: the pair is not simulated or a setting is out of range.
    """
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
