"""
What the ``ekf_estimator`` builds at start, without ROS: its filter, initial state and cost.

The filter of an ``estimator_variant`` and ``implementation``, the rest state at the initial
voltage (stack Eq. 7, 12, 19) with its cache file checked, the held estimate before the
first block, and the filter's measured cost per block.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from de_node_common import jit
from de_node_common.stamp_guard import BlockGuard
from de_models import stack as mat
from de_self_sensing.charge_state_ekf import ChargeStateConfig
from de_self_sensing.charge_state_ekf import ChargeStateEkf
from de_self_sensing.ekf_block_step import EkfBlockStep
from de_self_sensing.ekf_block_step import TIMED_BLOCKS
from de_self_sensing.ekf_config import EkfConfig
from de_self_sensing.ekf_config import EkfEstimate
from de_self_sensing.ekf_filters import CompiledEkf
from de_self_sensing.ekf_filters import FilterpyEkf
from de_self_sensing.ekf_filters import IMPLEMENTATIONS
from de_self_sensing.ekf_filters import make_ekf
from de_self_sensing.ekf_model import EkfError
from de_self_sensing.sensor_based_estimator import SensorBasedEstimator
from de_models.stack import StackParameters

FEEDBACKS = ('estimate', 'sensor')
VARIANTS = ('paper', 'charge_state')
# Parameters that may change while running -> the EkfConfig fields they set.
LIVE_CONFIG = {name: name for name in (
    'measurement_noise', 'zeta_low', 'zeta_high', 'zeta_switch_charge', 'min_charge')}
# the node's implementation -> ChargeStateEkf's; 'unrolled' has none
CHARGE_STATE_IMPLEMENTATIONS = {'auto': 'auto', 'compiled': 'kernel', 'filterpy': 'reference'}


def check_choices(implementation: str, feedback: str, variant: str) -> str:
    """The ``estimator_variant``, once the three choices are known to go together."""
    if implementation not in IMPLEMENTATIONS:
        msg = (f"implementation must be one of {', '.join(IMPLEMENTATIONS)}, "
               f"got {implementation!r}")
        raise ValueError(msg)
    if feedback not in FEEDBACKS:
        msg = f"feedback must be one of {', '.join(FEEDBACKS)}, got {feedback!r}"
        raise ValueError(msg)
    if variant not in VARIANTS:
        msg = f'parameter estimator_variant must be one of {", ".join(VARIANTS)}, got {variant!r}'
        raise ValueError(msg)
    if variant == 'charge_state':
        if feedback == 'sensor':
            msg = ('estimator_variant charge_state needs feedback estimate: feedback sensor '
                   'runs no EKF')
            raise ValueError(msg)
        if implementation not in CHARGE_STATE_IMPLEMENTATIONS:
            msg = ("implementation of estimator_variant charge_state must be one of "
                   f"{', '.join(CHARGE_STATE_IMPLEMENTATIONS)}, got {implementation!r} "
                   '(its kernel runs compiled wherever numba is installed)')
            raise ValueError(msg)
    return variant


def charge_state_line(c: ChargeStateConfig | None) -> str:
    """The charge-state settings for the start-up line ('' for the paper's filter)."""
    if c is None:
        return ''
    return (f', then {c.zeta_steady:g} with time constant {c.settle:g} s after a misfit '
            f'above {c.threshold:g}, charge corrected at zeta <= {c.charge_zeta:g}, '
            f'current noise {c.current_noise:g} A')


def make_filter(config: EkfConfig, params: StackParameters,
                charge_config: ChargeStateConfig | None, implementation: str):
    """The paper's EKF (``charge_config`` None) or the charge-state one, on ``params``."""
    if charge_config is None:
        return make_ekf(config, params, implementation=implementation)
    kind = CHARGE_STATE_IMPLEMENTATIONS[implementation]
    if kind == 'kernel' and not jit.AVAILABLE:
        msg = f'the compiled charge-state EKF needs numba: {jit.IMPORT_ERROR}'
        raise EkfError(msg)
    return ChargeStateEkf(config, charge_config, params, implementation=kind)


def implementation_name(filt) -> str:
    """Which EKF runs, for the start-up line (auto resolves to one of the others)."""
    if isinstance(filt, ChargeStateEkf):
        if not filt.kernel:
            return 'numpy reference'
        return 'compiled with numba'  # make_filter refuses the kernel without numba
    if isinstance(filt, CompiledEkf):
        return 'compiled with numba'
    if isinstance(filt, FilterpyEkf):
        return 'filterpy'
    if jit.AVAILABLE:
        return 'unrolled'
    return f'unrolled (numba unavailable: {jit.IMPORT_ERROR})'


def rest_state(voltage: float, params: StackParameters, log) -> tuple[float, float]:
    """:func:`~de_models.stack.rest_state`, a cache file giving no finite result solved again."""
    eps0, q0 = mat.rest_state(voltage, params)
    if math.isfinite(eps0) and math.isfinite(q0):
        return eps0, q0
    memo = Path(mat.rest_state_memo(voltage, params))
    try:
        held = memo.read_text().strip()
    except OSError as err:
        held = f'unreadable: {err}'
    what = (f'rest-state cache {memo} holds {held!r}, not a finite strain and charge at '
            f'initial_voltage {voltage:g} V')
    try:
        memo.unlink()
    except OSError as err:
        msg = f'{what}, and it cannot be removed ({err}): remove it'
        raise ValueError(msg) from None
    eps0, q0 = mat.rest_state(voltage, params)
    if not (math.isfinite(eps0) and math.isfinite(q0)):
        msg = f'{what}; solved again: strain {eps0!r}, charge {q0!r} C'
        raise ValueError(msg)
    log.warning(f'{what}: removed, solved again and rewritten')
    return eps0, q0


def initial_estimate(eps0: float, q0: float, params: StackParameters,
                     config: EkfConfig | None) -> EkfEstimate:
    """
    The estimate held before the first block: the stack at rest at strain ``eps0`` with
    charge ``q0`` (C), unloaded; ``config`` None: sensor-based (no strain rate, covariance).
    """
    c_p = float(mat.capacitance(eps0, params))
    cov = (np.diag(config.initial_covariance) if config is not None else np.empty((0, 0)))
    return EkfEstimate(
        strain=eps0, strain_rate=0.0 if config is not None else math.nan,
        maxwell_strain=0.0, load_tension=0.0, load_force=0.0, displacement=eps0 * params.z0,
        charge=q0, energy=float(mat.energy_from_charge(q0, eps0, params)), capacitance=c_p,
        voltage_p=q0 / c_p, covariance=cov, observable=True, held_samples=0, zeta=math.nan)


def measure_cost(config: EkfConfig, params: StackParameters,
                 charge_config: ChargeStateConfig | None,
                 implementation: str) -> tuple[float, float]:
    """(a, b), s: the filter's wall time per block ``a + b n`` of n samples, measured charged."""
    # on a scratch filter, every sample corrected (the dearer path), blocks of 1 and 256
    # samples, the best of a few runs each
    cfg = dataclasses.replace(config, initial_charge=1.0e-5)
    scratch = make_filter(cfg, params, charge_config, implementation)
    volts = 1.0e-5 / float(mat.capacitance(cfg.initial_state[0], params))
    best = {}
    for n, runs in ((1, 30), (256, 5)):
        v, i = np.full(n, volts), np.zeros(n)
        times = []
        for _ in range(runs):
            t0 = time.perf_counter()
            scratch.step_block(v, i)
            times.append(time.perf_counter() - t0)
        best[n] = min(times)
    per_sample = max((best[256] - best[1]) / 255.0, 1e-9)
    return max(best[1] - per_sample, 0.0), per_sample


def say_cost(cost: tuple[float, float], sample_rate: float, log) -> None:
    """One start-up line: can the filter keep up with the sample rate, from what block on."""
    per_block, per_sample = cost
    period = 1.0 / sample_rate
    head = (f'real-time capability at {sample_rate:g} Hz: the filter takes '
            f'{per_block * 1e6:.0f} us per block + {per_sample * 1e6:.2f} us per sample '
            f'(sample period {period * 1e6:.3g} us)')
    if per_sample >= period:
        log.warning(f'{head}: it cannot keep up in real time at any block size (lockstep '
                    'only: in real time blocks are lost, and the charge is re-anchored after '
                    'each gap)')
        return
    smallest = math.ceil(per_block / (period - per_sample))
    log.info(f'{head}: it keeps up with blocks of at least {max(smallest, 1)} samples (the '
             f'filter alone; the first {TIMED_BLOCKS} blocks measure it with the messages)')


def build_step(p: dict, params: StackParameters, charge_config: ChargeStateConfig | None, *,
               count, log) -> EkfBlockStep:
    """
    The node's :class:`EkfBlockStep` from its parameter values ``p`` (by name), the material
    model and the charge-state settings (None: the paper's filter), its ``cost`` measured
    (:func:`measure_cost`; None: feedback sensor); :raises EkfError: naming the parameter.
    """
    eps0, q0 = rest_state(p['initial_voltage'], params, log)
    try:
        config = EkfConfig(sample_rate=p['sample_rate'], initial_charge=q0,
                           initial_state=(eps0, 0.0, 0.0, 0.0),
                           **{field: p[name] for name, field in LIVE_CONFIG.items()})
    except EkfError as err:
        bad = [n for n in LIVE_CONFIG if f'EkfConfig.{LIVE_CONFIG[n]} ' in str(err)]
        msg = f'bad parameter {bad[0] if bad else "?"}: {err}'
        raise EkfError(msg) from None
    estimate = p['feedback'] == 'estimate'
    filt = make_filter(config, params, charge_config, p['implementation']) if estimate else None
    sensor = None if estimate else SensorBasedEstimator(params, p['sample_rate'], q0)
    step = EkfBlockStep(
        filt, sensor, config, initial_estimate(eps0, q0, params, config if estimate else None),
        BlockGuard(p['max_stamp_step'], p['stamp_resync_count'], p['sample_rate']),
        max_block_samples=p['max_block_samples'], gap_tolerance=p['gap_charge_tolerance'],
        count=count, log=log)
    step.cost = (measure_cost(config, params, charge_config, p['implementation'])
                 if estimate else None)
    return step


def start_line(step: EkfBlockStep, prm: StackParameters, variant: str,
               charge_config: ChargeStateConfig | None) -> str:
    """The node's start-up line: what runs, on which settings and material model."""
    cfg = step.config
    running = (f' (EKF {variant}, {implementation_name(step.filter)})'
               if step.filter is not None else '')
    return (f'feedback {"sensor" if step.filter is None else "estimate"}{running}, '
            f'{cfg.sample_rate:g} Hz, q_p,min {cfg.min_charge:g} C, zeta {cfg.zeta_low:g} -> '
            f'{cfg.zeta_high:g} above {cfg.zeta_switch_charge:g} C'
            + charge_state_line(charge_config)
            + f'; C_p,0 {prm.c_p0:g} F, kappa {prm.kappa:g}, Y {prm.youngs_modulus:g} Pa, '
            f'z_0 {prm.z0:g} m')
