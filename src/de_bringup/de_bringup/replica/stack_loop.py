"""
The stack's closed energy loop without ROS: bench, estimator, sliding-mode controller, setpoint.

A ``stack_fig8_*`` / ``stack_fig9_*`` scenario's four nodes in the lockstep's order, from the
same parameters (:func:`spec_from_nodes`), the controller being the node's own step
(:class:`de_controllers.smc_loop.SmcLoop`); series as the bag's (:class:`StackRun`). What it
does not model raises :class:`ReplicaError`. Notes: docs/STACK.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from de_controllers.feedforward import SetpointLimits
from de_controllers.smc import SmcConfig
from de_controllers.smc_loop import SmcLoop
from de_controllers.waveforms import make_waveform
from de_controllers.waveforms import Waveform
from de_hw_sim.bench_model import Command
from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.stack import DriveConfig
from de_hw_sim.stack_bench import StackFlybackBench
from de_hw_sim.stack_bench import StackFlybackBenchConfig
from de_node_common.codes import MODE_POWER
from de_node_common.codes import QUANTITY_ENERGY
from de_node_common.measurement_gate import MeasurementGate
import numpy as np

from de_bringup.analysis import stack as sa
from de_bringup.replica.stack_budget import FS
from de_models import stack as mat
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_filters import make_ekf
from de_self_sensing.sensor_based_estimator import SensorBasedEstimator
from de_models.stack import StackParameters

#: stack_fig8's window of the energy spread, s (Section 5.3: "between 50 and 60 ms").
FIG8_WINDOW = (0.05, 0.06)
#: stack_fig9's charge-up, left out of the sweep's evaluation, s.
FIG9_SETTLE = 0.015


class ReplicaError(ValueError):
    """A loop the replica does not model, or a run that left what it models."""


@dataclasses.dataclass(frozen=True)
class StackLoopSpec:
    """One closed-loop stack run."""

    waveform: Waveform  # the setpoint waveform, t (s) -> value (the quantity's unit).
    duration: float  # sim time, s.
    quantity: int = QUANTITY_ENERGY  # Setpoint.quantity of the waveform (4: ENERGY, J).
    # ``estimate`` (EKF, self-sensing) or ``sensor`` (current and laser).
    feedback: Literal['estimate', 'sensor'] = 'estimate'
    smc: SmcConfig = dataclasses.field(default_factory=SmcConfig)  # the sliding-mode controller.
    # the bench's converter.
    flyback: FlybackConfig = dataclasses.field(default_factory=FlybackConfig)
    mechanics: Literal['free', 'blocked'] = 'free'  # ``free`` or ``blocked`` (the rig of Fig. 8).
    blocked_strain: float = 0.0  # the strain held when blocked, 1.
    initial_voltage: float = 0.0  # v_p at t = 0, V (bench and estimator).
    block_size: int = 1  # samples per block (1: the paper's per-sample control).
    seed: int = 0  # the bench's noise seed.
    feedforward_time: float = 5.0e-3  # the controller's load low-pass, s.
    feedforward_strain_time: float = 2.0e-3  # the controller's strain low-pass, s.


# The scenario parameters the replica takes, per node (the nodes' names for them).
_BENCH = {'transducer', 'power_stage', 'sample_rate', 'block_size', 'seed', 'lockstep_timeout',
          'mechanics', 'blocked_strain', 'initial_voltage'}
_WAVEFORM = {'quantity', 'shape', 'period', 'lead', 'offset', 'amplitude', 'sweep_start',
             'sweep_end', 'sweep_duration', 'sweep_method', 'step_times', 'step_values',
             'initial', 'minimum', 'maximum', 'frequency', 'phase', 'value'}
_ESTIMATOR = {'feedback', 'initial_voltage'}
_SMC = {'law': 'law', 'adaptive': 'adaptive_current', 'peak_current': 'peak_current_max',
        'peak_current_min': 'peak_current_min'}


def spec_from_nodes(nodes, duration: float, *,
                    flyback: FlybackConfig | None = None) -> StackLoopSpec:
    """The spec of a scenario's four nodes; ReplicaError for what the replica does not model."""
    by_name = {node.executable: dict(node.parameters) for node in nodes}
    if set(by_name) != {'bench', 'setpoint_waveform', 'ekf_estimator', 'smc_controller'}:
        msg = (f'the replica runs bench + setpoint_waveform + ekf_estimator + smc_controller, '
               f'got {", ".join(sorted(by_name))}')
        raise ReplicaError(msg)
    for name, known in (('bench', _BENCH), ('setpoint_waveform', _WAVEFORM),
                        ('ekf_estimator', _ESTIMATOR), ('smc_controller', set(_SMC))):
        extra = set(by_name[name]) - known
        if extra:
            msg = f'{name} parameter(s) not modelled by the replica: {", ".join(sorted(extra))}'
            raise ReplicaError(msg)
    bench, wave, est = by_name['bench'], by_name['setpoint_waveform'], by_name['ekf_estimator']
    if (bench.get('transducer'), bench.get('power_stage')) != ('stack', 'flyback'):
        raise ReplicaError('the replica runs the stack on the flyback converter')
    if bench.get('sample_rate', FS) != FS:
        raise ReplicaError(f'the replica runs at {FS:g} Hz, got {bench["sample_rate"]:g}')
    block = bench.get('block_size', 1)
    if not math.isclose(wave['period'], block / FS, rel_tol=1e-12):
        msg = f'setpoint period {wave["period"]:g} s is not the block period {block / FS:g} s'
        raise ReplicaError(msg)
    voltage = bench.get('initial_voltage', 0.0)
    if est.get('initial_voltage', 0.0) != voltage:
        raise ReplicaError('bench and estimator start from different voltages')
    return StackLoopSpec(
        waveform=make_waveform(wave['shape'], wave), duration=duration,
        quantity=wave['quantity'],
        feedback='sensor' if est.get('feedback') == 'sensor' else 'estimate',
        smc=SmcConfig(**{_SMC[k]: v for k, v in by_name['smc_controller'].items()}),
        flyback=flyback if flyback is not None else FlybackConfig(),
        mechanics=bench.get('mechanics', 'free'), blocked_strain=bench.get('blocked_strain', 0.0),
        initial_voltage=voltage, block_size=block, seed=bench.get('seed', 0))


def _bench(spec: StackLoopSpec) -> StackFlybackBench:
    """The bench node's model (de_hw_sim.models.make_bench_model) with ``spec.flyback``."""
    if spec.mechanics not in ('free', 'blocked'):
        raise ReplicaError(f"mechanics must be 'free' or 'blocked', got {spec.mechanics!r}")
    strain = spec.blocked_strain if spec.mechanics == 'blocked' else 0.0
    return StackFlybackBench(StackFlybackBenchConfig(
        sample_rate=FS, seed=spec.seed, initial_voltage=spec.initial_voltage,
        mechanics=spec.mechanics, flyback=spec.flyback,
        drive=DriveConfig(step_times=(0.0,), step_strains=(strain,), time_constant=1.0e-3)))


def _seconds(ns: int) -> float:
    """A stamp in integer ns as the bag reader's time: sec + nanosec 1e-9, s."""
    return ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9


def run_loop(spec: StackLoopSpec) -> sa.StackRun:
    """The loop block by block: the graph's bag's series (ReplicaError: non-finite, diverged)."""
    n = spec.block_size
    params = StackParameters()
    bench = _bench(spec)
    eps0, q0 = mat.rest_state(spec.initial_voltage, params)
    if spec.feedback == 'estimate':
        ekf = make_ekf(EkfConfig(sample_rate=FS, initial_charge=q0,
                                 initial_state=(eps0, 0.0, 0.0, 0.0)), params,
                       implementation='auto')
        sensor = None
    else:
        ekf = None
        sensor = SensorBasedEstimator(params, FS, q0)
    # the node's defaults: setpoint ranges, queue, stamp guard (0.1 s, 3), no watchdog
    limits = SetpointLimits(energy_max=spec.smc.energy_max, voltage_max=2500.0,
                            strain_min=0.0, strain_max=0.05, force_max=10.0)
    loop = SmcLoop(spec.smc, params, limits, MeasurementGate(100_000_000, 3, 0.0),
                   queue_size=1000, feedforward_time=spec.feedforward_time,
                   feedforward_strain_time=spec.feedforward_strain_time)
    period_ns = round(n / FS * 1e9)
    next_grid, last_value = 0, None
    blocks = max(1, math.ceil(spec.duration * FS / n - 1e-9))
    truth = {k: np.empty(blocks) for k in ('t', 'energy', 'strain', 'force', 'voltage_p',
                                           'charge')}
    estimate = {k: np.empty(blocks) for k in ('t', 'energy', 'strain', 'load_force', 'charge')}
    command = {k: np.empty(blocks) for k in ('t', 'power', 'peak_current', 'mode', 'voltage')}
    setpoint: dict[str, list[float]] = {'t': [], 'quantity': [], 'value': []}
    applied = Command()
    for b in range(blocks):
        first = b * n
        out = bench.simulate_block(applied, n, 0.0)
        tr = out.truth
        t_ns = round(first * 1e9 / FS) + round((n - 1) * 1e9 / FS)  # the last sample's stamp
        t = _seconds(t_ns)
        for key, value in (('t', t), ('energy', tr.energy), ('strain', tr.strain),
                           ('force', tr.force), ('voltage_p', tr.voltage_p),
                           ('charge', tr.charge)):
            truth[key][b] = value
        if ekf is not None:
            est = ekf.step_block(out.voltage, out.current)
            why = ekf.diverged()
            if why:
                raise ReplicaError(f'block {b}: the EKF diverged ({why})')
        else:
            est = sensor.step_block(out.current, float(tr.strain))
        if not all(math.isfinite(x) for x in (est.strain, est.displacement, est.energy)):
            raise ReplicaError(f'block {b}: a non-finite estimate')
        for key, value in (('t', t), ('energy', est.energy), ('strain', est.strain),
                           ('load_force', est.load_force), ('charge', est.charge)):
            estimate[key][b] = value
        # the setpoint source's grid up to this stamp, equal values not repeated
        while next_grid * period_ns <= t_ns:
            s_ns = next_grid * period_ns
            value = float(spec.waveform.value(s_ns * 1e-9))
            next_grid += 1
            if value == last_value:
                continue
            last_value = value
            if loop.on_setpoint(spec.quantity, value, s_ns) is None:
                for key, v in (('t', _seconds(s_ns)), ('quantity', spec.quantity),
                               ('value', value)):
                    setpoint[key].append(v)
        answer = loop.on_estimate(b * n + n - 1, t_ns, est.energy, est.strain, est.strain_rate,
                                  est.load_force).command
        power, current = answer.power, answer.peak_current
        applied = Command(mode=MODE_POWER, power=power, peak_current=current)
        for key, value in (('t', t), ('power', power), ('peak_current', current),
                           ('mode', MODE_POWER), ('voltage', 0.0)):
            command[key][b] = value
    return sa.StackRun(truth=truth, estimate=estimate, command=command,
                       setpoint={k: np.asarray(v, dtype=float) for k, v in setpoint.items()})


def fig9_bode(run: sa.StackRun, sweep) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """stack_fig9's frequency response of a run of ``sweep``: (Hz, dB, degrees) per band."""
    return sa.sweep_bode(run, start=0.0, f0=sweep.start_frequency, f1=sweep.end_frequency,
                         duration=sweep.duration, amplitude=sweep.amplitude,
                         settle=FIG9_SETTLE)


def fig9_cutoff(run: sa.StackRun, sweep) -> float:
    """stack_fig9's -3 dB frequency of a sweep run, Hz (:func:`fig9_bode`)."""
    freqs, gains, _ = fig9_bode(run, sweep)
    return sa.cutoff_frequency(freqs, gains)


def fig8_energy_std(run: sa.StackRun) -> float:
    """stack_fig8's energy spread: std of the true energy over 50-60 ms, mJ."""
    return sa.energy_spread(run, *FIG8_WINDOW)['energy_std']
