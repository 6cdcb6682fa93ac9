"""
Did a run stay inside the hardware limits, with every number finite? Checked from its bag alone.

A bag is a bench run when it has ``/voltage``. The recorder keeps the bench's identity and
ratings in the bag (``custom_data: bench``: transducer, power stage, sample rate,
``rated_voltage``, ``rated_energy``; :data:`de_bringup.nodes.recorder_node.BENCH_INFO`), and the
limits below are then the bench's own: a lab's lowered rating is checked as lowered, a stack
at any rate as a stack (guessed from the rate, a 10 kHz stack bag at 45 mJ passed as a tube). A bag without
them (older, or recorded apart from a bench) is recognised by its sample rate and its truth:
20 kHz is the stack on the flyback converter; the RC reference load (any rate, 1024 Hz by
default) has no mechanics, so every ``/truth`` displacement and strain is NaN and its
capacitance constant; any other bench (1024 Hz by default) is the tube on the HVA, with the
default ratings.

Limits (the ones the benches and controllers enforce):

- tube/HVA: every commanded voltage within the actuator's 0-2 kV (000_5ecb031110125d4a.txt,
  Sec. III-C; ``pi_controller`` clamps there) and every measured terminal sample within the
  amplifier's +-5 kV range (``de_hw_sim.hva``), 0.1 % for the monitor noise;
- stack/flyback (``de_hw_sim.flyback``): the true field energy at or below the converter's
  cut-off U_c,diel,max (27 mJ, Fig. 4) and the true voltage across C_p at or below 3 kV, each
  within one energy packet: the cut-off and the over-voltage protection act at packet
  boundaries, so one packet at the converter's largest peak current (Delta U_max = L_m
  I_m,max^2 / 2 = 0.3 mJ at 10 A, stack Eq. 5) and the voltage it moves at 3 kV on C_p0 = 6 nF
  (Delta U_max / (C_p0 3 kV) = 16.7 V) are their resolution; and every measured terminal
  current sample within I_m,max / n = 10 A / 2490 = 4.02 mA, the secondary winding's peak current
  at the converter's largest peak magnetizing current (a flyback's secondary starts at the
  primary peak divided by the turns ratio). The bench measures sample averages of BCM
  triangles, at most half of that peak (1.9 mA at 8 A, 2.4 mA at 10 A near 3 kV), plus 2 uA
  noise: the check catches a broken power stage or sensor, not an operating point.

Finite values (a NaN or inf in a bag is a failure, except where documented as not measured):

- every ``/voltage`` and ``/current`` sample;
- ``/command``: the field its mode uses (VOLTAGE: ``voltage``; POWER: ``peak_current``, and
  ``power`` in -1 / 0 / +1); another mode is reported too;
- ``/truth``: every field, except the ones the bench documents as not measured: the tube's
  ``force`` (its bench has no load cell, ``de_hw_sim.tube_bench``), the RC load's
  ``displacement``, ``strain`` and ``force`` (no mechanics, ``de_hw_sim.rc_load``);
- ``/strain`` (StrainEstimate): ``displacement``, ``strain`` and ``capacitance`` always (no
  estimator leaves them out); ``strain_rate``, ``load_force``, ``charge`` and ``energy`` are
  NaN where not estimated (the message's definition), so NaN is allowed there, but in a
  message that carries a covariance (the EKF's self-sensing estimate, ``ekf_estimator``: the
  state eps, eps_dot, eps_1, q_p and the load are estimated) they and the covariance must be
  finite; inf is never allowed, and ``charge`` or ``energy`` finite in some messages and NaN
  in others is reported (an estimator estimates them throughout, as the EKF, or never, as
  ``fft_estimator``).

The test suite runs :func:`check_bag` on every bag its tests recorded (root ``conftest.py``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from de_bringup.analysis.series import topic_summary
from de_rosbag.reader import messages
from de_rosbag.reader import read_topics
from de_rosbag.opening import bag_custom_data
from de_rosbag.opening import closing_bag
from de_node_common.codes import MODE_POWER
from de_node_common.codes import MODE_VOLTAGE

TUBE_RATE, STACK_RATE = 1024.0, 20000.0
TUBE_COMMAND_MAX = 2000.0  # V
HVA_RANGE = 5000.0  # V (+ monitor noise)
# The flyback converter (de_hw_sim.flyback.FlybackConfig defaults; test_limits_check checks
# that they agree).
STACK_ENERGY_MAX = 27.0e-3  # J, U_c,diel,max: 1/2 6 nF (3 kV)^2
STACK_VOLTAGE_MAX = 3000.0  # V
STACK_PEAK_CURRENT_MAX = 10.0  # A, the largest I_m,max
STACK_TURNS_RATIO = 2490.0  # n = N_s / N_p (identified from Fig. 9, docs/STACK.md)
STACK_MAGNETIZING_INDUCTANCE = 6.0e-6  # H, L_m
STACK_CAPACITANCE_0 = 6.0e-9  # F, C_p0 (Table 1)
STACK_PACKET = 0.5 * STACK_MAGNETIZING_INDUCTANCE * STACK_PEAK_CURRENT_MAX ** 2  # J, stack Eq. 5
STACK_ENERGY_LIMIT = STACK_ENERGY_MAX + STACK_PACKET  # J
STACK_VOLTAGE_LIMIT = STACK_VOLTAGE_MAX + STACK_PACKET / (STACK_CAPACITANCE_0
                                                          * STACK_VOLTAGE_MAX)  # V
STACK_CURRENT_MAX = STACK_PEAK_CURRENT_MAX / STACK_TURNS_RATIO  # A, secondary peak

TRUTH_FIELDS = ('displacement', 'strain', 'force', 'capacitance', 'charge', 'energy',
                'voltage_p')
NOT_MEASURED = {'stack': (), 'tube': ('force',), 'rc': ('displacement', 'strain', 'force')}
ESTIMATE_ALWAYS = ('displacement', 'strain', 'capacitance')
ESTIMATE_IF_ESTIMATED = ('strain_rate', 'load_force', 'charge', 'energy')


def _max_abs(values: np.ndarray) -> float:
    return float(np.max(np.abs(values))) if values.size else 0.0


def _count(mask: np.ndarray) -> str:
    n = int(np.count_nonzero(mask))
    return f'{n} non-finite value{"s" if n != 1 else ""}'


@dataclasses.dataclass(frozen=True)
class BenchRating:
    """What a bag's bench was and the limits it is held to (module docstring)."""

    kind: str  # 'stack', 'rc' or 'tube'
    voltage: float  # V: the tube's command range 0..voltage, the stack's v_p cut-off
    energy: float = STACK_ENERGY_MAX  # J, the stack's cut-off
    recorded: bool = False  # from the bag's custom_data, not guessed


KINDS = {('tube', 'hva'): 'tube', ('stack', 'flyback'): 'stack'}


def bench_rating(path: Path | str, rate: float,
                 truth: dict[str, np.ndarray] | None) -> BenchRating:
    """The bench of a bag: as recorded (``custom_data: bench``), else as guessed."""
    try:
        info = json.loads(bag_custom_data(path).get('bench', '{}'))
    except ValueError:
        info = {}
    kind = KINDS.get((info.get('transducer'), info.get('power_stage')))
    if info.get('transducer') == 'rc':
        kind = 'rc'
    if kind is not None:
        default = STACK_VOLTAGE_MAX if kind == 'stack' else TUBE_COMMAND_MAX
        return BenchRating(kind, float(info.get('rated_voltage', default)),
                           float(info.get('rated_energy', STACK_ENERGY_MAX)), recorded=True)
    kind = _bench(rate, truth)
    return BenchRating(kind, STACK_VOLTAGE_MAX if kind == 'stack' else TUBE_COMMAND_MAX)


def _bench(rate: float, truth: dict[str, np.ndarray] | None) -> str:
    """``stack``, ``rc`` or ``tube`` by the sample rate and the truth (module docstring)."""
    if rate == STACK_RATE:
        return 'stack'
    if truth is not None and truth['capacitance'].size and (
            np.isnan(truth['displacement']).all() and np.isnan(truth['strain']).all()
            and np.all(truth['capacitance'] == truth['capacitance'][0])):
        return 'rc'
    return 'tube'


def _check_samples(path, read: dict[str, dict[str, np.ndarray]]
                   ) -> tuple[list[str], float, dict]:
    out: list[str] = []
    series = {}
    rate = math.nan
    for topic in ('voltage', 'current'):
        if f'/{topic}' not in read:
            continue
        s = read[f'/{topic}']
        series[topic] = s['data']
        bad = ~np.isfinite(s['data'])
        if bad.any():
            out.append(f'{path}: {_count(bad)} in the {topic} samples')
        if topic == 'voltage':
            rate = float(s['sample_rate'][0]) if s['sample_rate'].size else math.nan
    return out, rate, series


def _check_command(path, cmd: dict[str, np.ndarray]) -> list[str]:
    out = []
    mode = cmd['mode']
    voltage_mode, power_mode = mode == MODE_VOLTAGE, mode == MODE_POWER
    if not (voltage_mode | power_mode).all():
        modes = sorted({int(m) for m in mode[~(voltage_mode | power_mode)]})
        out.append(f'{path}: command mode {modes} is neither VOLTAGE ({MODE_VOLTAGE}) nor '
                   f'POWER ({MODE_POWER})')
    bad = voltage_mode & ~np.isfinite(cmd['voltage'])
    if bad.any():
        out.append(f'{path}: {_count(bad)} in command.voltage (mode VOLTAGE)')
    bad = power_mode & ~np.isfinite(cmd['peak_current'])
    if bad.any():
        out.append(f'{path}: {_count(bad)} in command.peak_current (mode POWER)')
    bad = power_mode & ~np.isin(cmd['power'], (-1, 0, 1))
    if bad.any():
        out.append(f'{path}: command.power outside -1 / 0 / +1 in {int(bad.sum())} command(s)')
    return out


def _check_truth(path, truth: dict[str, np.ndarray], bench: str) -> list[str]:
    out = []
    for name in TRUTH_FIELDS:
        if name in NOT_MEASURED[bench]:
            continue
        bad = ~np.isfinite(truth[name])
        if bad.any():
            out.append(f'{path}: {_count(bad)} in truth.{name} ({bench} bench)')
    return out


def _read_estimates(path) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """The scalar fields and the covariance of every ``/strain`` message."""
    fields: dict[str, list] = {n: [] for n in (*ESTIMATE_ALWAYS, *ESTIMATE_IF_ESTIMATED)}
    covariances = []
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == '/strain']
        for _, _, msg in messages(path, reader, conns):
            for name, column in fields.items():
                column.append(getattr(msg, name))
            covariances.append(np.asarray(msg.covariance, dtype=float))
    return {n: np.asarray(v, dtype=float) for n, v in fields.items()}, covariances


def _check_estimate(path) -> list[str]:
    est, covariances = _read_estimates(path)
    out = []
    for name in ESTIMATE_ALWAYS:
        bad = ~np.isfinite(est[name])
        if bad.any():
            out.append(f'{path}: {_count(bad)} in strain.{name} (always estimated)')
    has_cov = np.array([c.size > 0 for c in covariances], dtype=bool)
    cov_bad = sum(int(not np.all(np.isfinite(c))) for c in covariances)
    if cov_bad:
        out.append(f'{path}: non-finite covariance in {cov_bad} strain estimate(s)')
    for name in ESTIMATE_IF_ESTIMATED:
        values = est[name]
        bad = np.isinf(values) | (has_cov & np.isnan(values))
        if bad.any():
            out.append(f'{path}: {_count(bad)} in strain.{name} (inf, or NaN in an estimate '
                       'with a covariance, which estimates it)')
        elif name in ('charge', 'energy') and np.isnan(values).any() and not np.isnan(
                values).all():
            out.append(f'{path}: strain.{name} NaN in {int(np.isnan(values).sum())} of '
                       f'{values.size} estimates (estimated in the others)')
    return out


def check_bag(path: Path | str) -> list[str]:
    """The limit violations and non-finite values of one bag, one line each (empty: none)."""
    topics = {t for t, _, n in topic_summary(path) if n > 0}
    if '/voltage' not in topics:
        return []
    wanted = {topic: fields for topic, fields in (
        ('/voltage', ['data', 'sample_rate']), ('/current', ['data', 'sample_rate']),
        ('/truth', list(TRUTH_FIELDS)), ('/command', ['mode', 'voltage', 'power', 'peak_current']))
        if topic in topics}
    read = read_topics(path, wanted)  # one pass (the estimates' covariances: one more)
    out, rate, samples = _check_samples(path, read)
    truth = read.get('/truth')
    rating = bench_rating(path, rate, truth)
    bench = rating.kind
    if '/command' in topics:
        out += _check_command(path, read['/command'])
    if truth is not None:
        out += _check_truth(path, truth, bench)
    if '/strain' in topics:
        out += _check_estimate(path)
    if bench == 'tube' and (rating.recorded or rate == TUBE_RATE):
        v = samples['voltage']
        if _max_abs(v[np.isfinite(v)]) > HVA_RANGE * 1.001:
            out.append(f'{path}: terminal voltage {_max_abs(v[np.isfinite(v)]):.1f} V beyond '
                       f'the HVA range {HVA_RANGE:g} V')
        if '/command' in topics:
            cmd = read['/command']['voltage']
            cmd = cmd[np.isfinite(cmd)]
            if cmd.size and (cmd.max() > rating.voltage or cmd.min() < 0.0):
                out.append(f'{path}: command {cmd.min():.1f} .. {cmd.max():.1f} V outside the '
                           f'actuator\'s 0-{rating.voltage:g} V')
    elif bench == 'stack':
        if truth is not None:
            energy = truth['energy'][np.isfinite(truth['energy'])]
            if energy.size and energy.max() > rating.energy + STACK_PACKET:
                out.append(f'{path}: field energy {energy.max() * 1e3:.3f} mJ beyond the '
                           f'cut-off {rating.energy * 1e3:g} mJ (+ one '
                           f'{STACK_PACKET * 1e3:g} mJ packet)')
            v_p = truth['voltage_p'][np.isfinite(truth['voltage_p'])]
            v_packet = STACK_PACKET / (STACK_CAPACITANCE_0 * rating.voltage)
            if _max_abs(v_p) > rating.voltage + v_packet:
                out.append(f'{path}: voltage across C_p {_max_abs(v_p):.1f} V beyond '
                           f'{rating.voltage:g} V (+ {v_packet:.1f} V, one packet)')
        if 'current' in samples:
            i = samples['current'][np.isfinite(samples['current'])]
            if _max_abs(i) > STACK_CURRENT_MAX:
                out.append(f'{path}: terminal current {_max_abs(i) * 1e3:.3f} mA beyond the '
                           f'converter\'s {STACK_CURRENT_MAX * 1e3:g} mA (I_m,max / n)')
    return out
