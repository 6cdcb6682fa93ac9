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
"""

from __future__ import annotations

import dataclasses

from de_hw_sim.bench_model import BenchModel
from de_hw_sim.bench_model import BenchModelError
from de_hw_sim.rc_load import RcLoadBench
from de_hw_sim.rc_load import RcLoadConfig
from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_hw_sim.tube import TubeConfig
from de_hw_sim.tube_bench import TubeHvaBench
from de_hw_sim.tube_bench import TubeHvaBenchConfig

MODEL_PAIRS = (('rc', 'ideal'), ('tube', 'hva'), ('stack', 'flyback'))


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


def make_bench_model(transducer: str, power_stage: str, *, sample_rate: float, seed: int,
                     options: ModelOptions) -> BenchModel:
    """
    Build the model of a (transducer, power_stage) pair.

    :raises BenchModelError: the pair is not simulated or a setting is out of range.
    """
    pair = (transducer, power_stage)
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
        return StackFlybackBench(StackFlybackBenchConfig(
            sample_rate=sample_rate, seed=seed, initial_voltage=options.initial_voltage,
            mechanics=options.mechanics, drive=drive))
    known = ', '.join(f'{t}/{s}' for t, s in MODEL_PAIRS)
    msg = f'transducer/power_stage {transducer}/{power_stage} is not simulated (known: {known})'
    raise BenchModelError(msg)
