"""
The stack bench's per-sample loop, one function that runs compiled by numba or as plain Python.

:func:`run_block`: per sample the flyback's packets (stack Eq. 5), then the stack
(:mod:`de_models.stack_sample`), the measured terminal signals (stack Eq. 12 plus noise) and the
truth at the block's last sample. No ``fastmath``: compiled and ``run_block.py_func`` give the same
bits. The workspace ``w`` (:func:`workspace`: ``P_*``, ``S_*``, ``C_*``, ``W_DRIVE*``) is updated
in place; failures come back as a status. Why one call of few arguments: docs/STACK.md, "The stack
bench's compiled loop".
"""

from __future__ import annotations

import math

from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE
from de_models import flyback as flyback_model
from de_models import stack as stack_model
from de_models.compiled import cache_depends_on
from de_models import stack_sample
from de_models.flyback import converter_sample
from de_models.stack import StackParameters
from de_models.stack_sample import free_sample
from de_models.stack_sample import held_load_force
from de_models.stack_sample import held_sample
from de_models.stack_sample import P_KAPPA
from de_models.stack_sample import strain_capacitance
from de_node_common.jit import njit

from de_hw_sim.flyback import FlybackConfig
from de_hw_sim.stack import DriveConfig


# The workspace ``w``, one float64 array (:func:`workspace`): the constant parameters, the state,
# the noise cursors and the drive, so that a block is one call of few arguments.
# Its constant parameters (indices ``P_*``): the stack's coefficient vector first
# (de_models.stack_sample.coefficients, its P_* indices), then C_p0 and R_s, the sample timing,
# the drive, the sensors' noise, the flyback's parameters (de_hw_sim.flyback.FlybackConfig) and
# the load range taken.
(P_C_P0, P_R_S, P_DT, P_INV_DT, P_H, P_SUBSTEPS, P_HELD, P_OMEGA, P_AREA0, P_MASS_Z0, P_Z0,
 P_VOLTAGE_NOISE, P_CURRENT_NOISE, P_SIGNAL_NOISE, P_DISPLACEMENT_NOISE, P_FORCE_NOISE,
 P_MAGNETIZING_INDUCTANCE, P_INPUT_VOLTAGE, P_TURNS_RATIO, P_MAX_ENERGY, P_MAX_VOLTAGE,
 P_HYSTERESIS_BAND, P_VOLTAGE_MODE_PEAK_CURRENT, P_MAX_PEAK_CURRENT, P_PROTECTION_BAND,
 P_PROTECTION_PEAK_CURRENT, P_LOAD_LOW, P_LOAD_HIGH) = range(stack_sample.N_COEFFICIENTS, 37)
# Its state (indices ``S_*``, :func:`initial_state`): eps (1), eps_dot (1/s), eps_1 (1),
# q_p (C); the drive's reference (1) and the samples advanced (held); the packet in progress:
# phase, direction, its I_m,max (A); the hysteresis (+1 / 0 / -1), the protection (1 while
# discharging); the counters of de_hw_sim.flyback.FlybackConverter; the stream index of the
# next sample.
(S_EPS, S_EPS_DOT, S_EPS_1, S_Q, S_REFERENCE, S_SAMPLES, S_PHASE, S_DIRECTION, S_PEAK,
 S_HYSTERESIS, S_PROTECTING, S_PACKETS, S_PROTECTION_EVENTS, S_PROTECTION_ENERGY,
 S_WINDING_ENERGY, S_LOSS_ENERGY, S_CAPACITOR_ENERGY, S_SAMPLE_INDEX) = range(37, 55)
# Its noise cursors in ``normals`` (pair indices): the signal stream's next pair and its end,
# the sensor stream's next pair and its end.
C_NOISE_AT, C_NOISE_END, C_SENSOR_AT, C_SENSOR_END = range(55, 59)
# Its drive (held): the number of steps m, then m step times (s), then m strains (1).
W_DRIVE_STEPS = 59
W_DRIVE = 60
# run_block's status (its first return value)
OK = 0
STRAIN_OUT_OF_RANGE = 1  # the free stack left (STRAIN_MIN, STRAIN_MAX): (eps, charge) follow
HELD_NOT_FINITE = 2  # the held stack's state is not finite: (eps, eps_dot, eps_1, q) follow
BAD_MODE = 3  # the command mode is neither VOLTAGE nor POWER
PEAK_TOO_HIGH = 4  # the peak current exceeds max_peak_current: (peak) follows
BAD_BLOCK = 5  # fewer than 1 sample, or a load force not finite or outside the range taken
NOISE_SHORT = 6  # the signal stream holds fewer than n pairs: top it up, call again
SENSOR_SHORT = 7  # the sensor stream holds no pair: top it up, call again

_STRAIN_MIN = -0.5  # de_hw_sim.stack.STRAIN_MIN
_STRAIN_MAX = 0.9  # de_hw_sim.stack.STRAIN_MAX


@njit(cache=True, error_model='numpy')
def run_block(n, mode, power, v_set, peak_current, force, w, normals,  # noqa: C901
              v_out, i_out):
    """Advance the bench ``n`` samples (>= 1) under one command, in place on the workspace ``w``.
    ``mode``/``power``/``v_set`` (V)/``peak_current`` (A, 0: default) as in
    :meth:`FlybackConverter.sample`; ``force``: load, N, tension +, finite and within
    ``[w[P_LOAD_LOW], w[P_LOAD_HIGH]]``; ``normals``: standard normals, the signal pairs (one per
    sample) and sensor pairs (one per block) between the cursors in ``w``; ``v_out`` (V), ``i_out``
    (A): n values written. Returns (status, (displacement m, strain 1, force N, C_p F, q_p C, U J,
    v_p V)) at the last sample. A bad argument is ``BAD_BLOCK``; every status but ``OK``,
    ``STRAIN_OUT_OF_RANGE`` and ``HELD_NOT_FINITE`` leaves ``w`` as it was."""
    nan = math.nan
    if n < 1 or not (math.isfinite(force) and w[P_LOAD_LOW] <= force <= w[P_LOAD_HIGH]):
        return BAD_BLOCK, (nan, nan, nan, nan, nan, nan, nan)
    if mode == MODE_VOLTAGE:
        if peak_current <= 0.0:
            peak_current = w[P_VOLTAGE_MODE_PEAK_CURRENT]
    elif mode != MODE_POWER:
        return BAD_MODE, (nan, nan, nan, nan, nan, nan, nan)
    if peak_current > w[P_MAX_PEAK_CURRENT]:
        return PEAK_TOO_HIGH, (peak_current, nan, nan, nan, nan, nan, nan)
    signal_noise = w[P_SIGNAL_NOISE] > 0.0
    noise_at = int(w[C_NOISE_AT])
    if signal_noise and noise_at + n > int(w[C_NOISE_END]):
        return NOISE_SHORT, (nan, nan, nan, nan, nan, nan, nan)
    sensor_at = int(w[C_SENSOR_AT])
    if sensor_at >= int(w[C_SENSOR_END]):
        return SENSOR_SHORT, (nan, nan, nan, nan, nan, nan, nan)
    c_p0 = w[P_C_P0]
    # the rated envelope as a charge (FlybackConfig.rated_charge): min(sqrt(2 U_max C_p0),
    # v_max C_p0), C
    q_rated = math.sqrt(2.0 * w[P_MAX_ENERGY] * c_p0)
    q_rated_v = w[P_MAX_VOLTAGE] * c_p0
    if q_rated_v < q_rated:
        q_rated = q_rated_v
    kappa = w[P_KAPPA]
    r_s = w[P_R_S]
    dt = w[P_DT]
    inv_dt = w[P_INV_DT]
    held = w[P_HELD] > 0.0
    eps = w[S_EPS]
    eps_dot = w[S_EPS_DOT]
    eps_1 = w[S_EPS_1]
    q = w[S_Q]
    reference = w[S_REFERENCE]
    samples = w[S_SAMPLES]
    phase = w[S_PHASE]
    direction = int(w[S_DIRECTION])
    peak = w[S_PEAK]
    hysteresis = int(w[S_HYSTERESIS])
    protecting = w[S_PROTECTING] > 0.0
    packets = w[S_PACKETS]
    protection_events = w[S_PROTECTION_EVENTS]
    protection_energy = w[S_PROTECTION_ENERGY]
    winding_energy = w[S_WINDING_ENERGY]
    loss_energy = w[S_LOSS_ENERGY]
    capacitor_energy = w[S_CAPACITOR_ENERGY]
    status = OK
    eps_last = q_last = c_last = cell = force
    bad0 = bad1 = bad2 = bad3 = nan
    for j in range(n):
        q0 = q
        c_p = strain_capacitance(1.0 - eps, c_p0, kappa)  # stack Eq. (7), F
        if j == n - 1:
            eps_last = eps
            q_last = q0
            c_last = c_p
            if held:  # the load cell's reaction (HeldStackIntegrator.load_force), N
                cell = held_load_force(eps, eps_dot, eps_1, q, reference, w[P_OMEGA],
                                       w[P_AREA0], w[P_MASS_Z0], w)
        qc, phase, direction, peak, hysteresis, protecting, packets, protection_events, \
            protection_energy, winding_energy, loss_energy, capacitor_energy = converter_sample(
                q0, c_p, dt, mode == MODE_POWER, power, v_set, peak_current, q_rated, r_s, w,
                P_MAGNETIZING_INDUCTANCE, phase, direction, peak, hysteresis, protecting,
                packets, protection_events, protection_energy, winding_energy, loss_energy,
                capacitor_energy)
        i = (qc - q0) * inv_dt  # sample average, A
        # --- the stack over the sample ---
        if held:
            e, v, e1, qn = held_sample(eps - reference, eps_dot, eps_1, q, i, w[P_H],
                                       int(w[P_SUBSTEPS]), w[P_OMEGA], w)
            if not (math.isfinite(e) and math.isfinite(v) and math.isfinite(e1)
                    and math.isfinite(qn)):
                status = HELD_NOT_FINITE
                bad0, bad1, bad2, bad3 = e + reference, v, e1, qn
                break
            samples += 1.0
            eps = e + reference
            eps_dot = v
            eps_1 = e1
            q = qn
            t_next = samples * dt  # the reference over the next sample (DriveConfig)
            m_steps = int(w[W_DRIVE_STEPS])
            strains = W_DRIVE + m_steps
            reference = w[strains]
            for s_k in range(m_steps):
                if t_next + 1e-12 >= w[W_DRIVE + s_k]:
                    reference = w[strains + s_k]
        else:
            x0, x1, x2, x3 = free_sample(eps, eps_dot, eps_1, q, i, force, w[P_H],
                                         int(w[P_SUBSTEPS]), w)
            if not _STRAIN_MIN < x0 < _STRAIN_MAX:  # also False for NaN
                status = STRAIN_OUT_OF_RANGE
                bad0, bad1 = x0, x3
                break
            eps = x0
            eps_dot = x1
            eps_1 = x2
            q = x3
        v_j = 0.5 * (q0 + q) / c_p + r_s * i  # stack Eq. (12), sample average
        if signal_noise:
            v_j = v_j + w[P_VOLTAGE_NOISE] * normals[2 * (noise_at + j)]
            i = i + w[P_CURRENT_NOISE] * normals[2 * (noise_at + j) + 1]
        i_out[j] = i
        v_out[j] = v_j
    w[S_EPS] = eps
    w[S_EPS_DOT] = eps_dot
    w[S_EPS_1] = eps_1
    w[S_Q] = q
    w[S_REFERENCE] = reference
    w[S_SAMPLES] = samples
    w[S_PHASE] = phase
    w[S_DIRECTION] = direction
    w[S_PEAK] = peak
    w[S_HYSTERESIS] = hysteresis
    w[S_PROTECTING] = 1.0 if protecting else 0.0
    w[S_PACKETS] = packets
    w[S_PROTECTION_EVENTS] = protection_events
    w[S_PROTECTION_ENERGY] = protection_energy
    w[S_WINDING_ENERGY] = winding_energy
    w[S_LOSS_ENERGY] = loss_energy
    w[S_CAPACITOR_ENERGY] = capacitor_energy
    if status != OK:
        return status, (bad0, bad1, bad2, bad3, nan, nan, nan)
    w[S_SAMPLE_INDEX] += n
    if signal_noise:
        w[C_NOISE_AT] = noise_at + n
    w[C_SENSOR_AT] = sensor_at + 1
    z0 = w[P_Z0]
    displacement = eps_last * z0 + w[P_DISPLACEMENT_NOISE] * normals[2 * sensor_at]
    measured_force = cell + w[P_FORCE_NOISE] * normals[2 * sensor_at + 1]
    return OK, (displacement, displacement / z0, measured_force, c_last, q_last,
                0.5 * q_last * q_last / c_last, q_last / c_last)


def workspace(
    stack: StackParameters, flyback: FlybackConfig, drive: DriveConfig, *, sample_time: float,
    substeps: int, held: bool, load_range: tuple[float, float], voltage_noise: float,
    current_noise: float, displacement_noise: float, force_noise: float, eps: float,
    charge: float,
) -> list[float]:
    """The workspace ``w`` of :func:`run_block`: the stack at rest, the converter idle, counters
    and cursors zero.
    ``sample_time``: T, s; ``held``: the drive holds the strain; ``load_range``: (lowest, highest)
    load, N; noises RMS in V, A, m, N; ``eps``: strain at t = 0 (the drive's first reference when
    held); ``charge``: q_p at t = 0, C."""
    steps = len(drive.step_times)
    w = [0.0] * (W_DRIVE + 2 * steps)
    w[:stack_sample.N_COEFFICIENTS] = stack_sample.coefficients(stack)
    w[P_C_P0] = stack.c_p0
    w[P_R_S] = stack.r_s
    w[P_DT] = sample_time
    w[P_INV_DT] = 1.0 / sample_time
    w[P_H] = sample_time / substeps
    w[P_SUBSTEPS] = substeps
    w[P_HELD] = 1.0 if held else 0.0
    w[P_OMEGA] = 1.0 / drive.time_constant
    w[P_AREA0] = stack.area0
    w[P_MASS_Z0] = stack.mass * stack.z0
    w[P_Z0] = stack.z0
    w[P_VOLTAGE_NOISE] = voltage_noise
    w[P_CURRENT_NOISE] = current_noise
    w[P_SIGNAL_NOISE] = 1.0 if voltage_noise > 0.0 or current_noise > 0.0 else 0.0
    w[P_DISPLACEMENT_NOISE] = displacement_noise
    w[P_FORCE_NOISE] = force_noise
    w[P_MAGNETIZING_INDUCTANCE] = flyback.magnetizing_inductance
    w[P_INPUT_VOLTAGE] = flyback.input_voltage
    w[P_TURNS_RATIO] = flyback.turns_ratio
    w[P_MAX_ENERGY] = flyback.max_energy
    w[P_MAX_VOLTAGE] = flyback.max_voltage
    w[P_HYSTERESIS_BAND] = flyback.hysteresis_band
    w[P_VOLTAGE_MODE_PEAK_CURRENT] = flyback.voltage_mode_peak_current
    w[P_MAX_PEAK_CURRENT] = flyback.max_peak_current
    w[P_PROTECTION_BAND] = flyback.protection_band
    w[P_PROTECTION_PEAK_CURRENT] = flyback.protection_peak_current
    w[P_LOAD_LOW], w[P_LOAD_HIGH] = load_range
    w[S_EPS] = eps
    w[S_Q] = charge
    w[S_REFERENCE] = eps
    w[W_DRIVE_STEPS] = steps
    w[W_DRIVE:W_DRIVE + steps] = drive.step_times
    w[W_DRIVE + steps:] = drive.step_strains
    return [float(v) for v in w]


# the machine code inlines the helpers of these modules (de_models.compiled)
cache_depends_on(run_block, stack_model, stack_sample, flyback_model)
