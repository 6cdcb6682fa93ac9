"""
Did a run stay inside the hardware limits, with every number finite? Checked from its bag alone.

Each bench (a ``voltage`` topic, per rig namespace) is judged by the recorder's ``custom_data:
bench`` (:data:`de_bringup.nodes.recorder_node.BENCH_INFO`), else guessed from its rate and truth.
Tube/HVA: terminal samples within +-``rated_voltage`` (+0.1 %: the monitor's noise), the probe
included, commands within 0 .. ``rated_voltage``. Stack/flyback:
true U <= ``rated_energy`` and v_p <= ``rated_voltage``, each plus one packet L_m I_m,max^2 / 2
(stack Eq. 5), terminal current within I_m,max / n. Finite: every sample, the command's used field,
every measured truth field, the estimates' (all of them with a covariance). docs/RUNNING.md, "The
hardware-limit check".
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
TUBE_RATED = 2100.0  # V at the terminal: 2 kV actuation + the 100 V probe (de_hw_sim)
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
    voltage: float  # V: the tube's terminal bound (probe included), the stack's v_p cut-off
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
        default = STACK_VOLTAGE_MAX if kind == 'stack' else TUBE_RATED
        return BenchRating(kind, float(info.get('rated_voltage', default)),
                           float(info.get('rated_energy', STACK_ENERGY_MAX)), recorded=True)
    kind = _bench(rate, truth)
    return BenchRating(kind, STACK_VOLTAGE_MAX if kind == 'stack' else TUBE_RATED)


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


def _read_estimates(path, topic: str) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """The scalar fields and the covariance of every message on ``topic`` (a StrainEstimate)."""
    fields: dict[str, list] = {n: [] for n in (*ESTIMATE_ALWAYS, *ESTIMATE_IF_ESTIMATED)}
    covariances = []
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for _, _, msg in messages(path, reader, conns):
            for name, column in fields.items():
                column.append(getattr(msg, name))
            covariances.append(np.asarray(msg.covariance, dtype=float))
    return {n: np.asarray(v, dtype=float) for n, v in fields.items()}, covariances


def _check_estimate(label, path, topic: str) -> list[str]:
    est, covariances = _read_estimates(path, topic)
    out = []
    for name in ESTIMATE_ALWAYS:
        bad = ~np.isfinite(est[name])
        if bad.any():
            out.append(f'{label}: {_count(bad)} in strain.{name} (always estimated)')
    has_cov = np.array([c.size > 0 for c in covariances], dtype=bool)
    cov_bad = sum(int(not np.all(np.isfinite(c))) for c in covariances)
    if cov_bad:
        out.append(f'{label}: non-finite covariance in {cov_bad} strain estimate(s)')
    for name in ESTIMATE_IF_ESTIMATED:
        values = est[name]
        bad = np.isinf(values) | (has_cov & np.isnan(values))
        if bad.any():
            out.append(f'{label}: {_count(bad)} in strain.{name} (inf, or NaN in an estimate '
                       'with a covariance, which estimates it)')
        elif name in ('charge', 'energy') and np.isnan(values).any() and not np.isnan(
                values).all():
            out.append(f'{label}: strain.{name} NaN in {int(np.isnan(values).sum())} of '
                       f'{values.size} estimates (estimated in the others)')
    return out


def rigs(path: Path | str) -> list[str]:
    """The namespaces of a bag's bench runs ('' the root, ``/act1`` for ``/act1/voltage``)."""
    return sorted(t[:-len('/voltage')] for t, msgtype, n in topic_summary(path)
                  if t.endswith('/voltage') and msgtype.endswith('/SampleBlock') and n > 0)


def check_bag(path: Path | str) -> list[str]:
    """Limit violations and non-finite values of every rig in a bag, one line each (none: [])"""
    out = []
    for ns in rigs(path):
        out += check_rig(path, ns)
    return out


def check_rig(path: Path | str, ns: str = '') -> list[str]:
    """:func:`check_bag` of the rig in namespace ``ns`` ('' the root); its lines name ``ns``."""
    topics = {t[len(ns):] for t, _, n in topic_summary(path)
              if n > 0 and t.startswith(ns + '/')}
    wanted = {ns + topic: fields for topic, fields in (
        ('/voltage', ['data', 'sample_rate']), ('/current', ['data', 'sample_rate']),
        ('/truth', list(TRUTH_FIELDS)), ('/command', ['mode', 'voltage', 'power', 'peak_current']))
        if topic in topics}
    read = {t[len(ns):]: series for t, series in read_topics(path, wanted).items()}
    label = f'{path} {ns}' if ns else path
    out, rate, samples = _check_samples(label, read)
    truth = read.get('/truth')
    rating = bench_rating(path, rate, truth)
    bench = rating.kind
    if '/command' in topics:
        out += _check_command(label, read['/command'])
    if truth is not None:
        out += _check_truth(label, truth, bench)
    if '/strain' in topics:
        out += _check_estimate(label, path, ns + '/strain')
    if bench == 'tube' and (rating.recorded or rate == TUBE_RATE):
        v = samples['voltage']
        if _max_abs(v[np.isfinite(v)]) > rating.voltage * 1.001:
            out.append(f'{label}: terminal voltage {_max_abs(v[np.isfinite(v)]):.1f} V beyond '
                       f'the rated {rating.voltage:g} V (the probe included)')
        if '/command' in topics:
            cmd = read['/command']['voltage']
            cmd = cmd[np.isfinite(cmd)]
            if cmd.size and (cmd.max() > rating.voltage or cmd.min() < 0.0):
                out.append(f'{label}: command {cmd.min():.1f} .. {cmd.max():.1f} V outside the '
                           f'actuator\'s 0-{rating.voltage:g} V')
    elif bench == 'stack':
        if truth is not None:
            energy = truth['energy'][np.isfinite(truth['energy'])]
            if energy.size and energy.max() > rating.energy + STACK_PACKET:
                out.append(f'{label}: field energy {energy.max() * 1e3:.3f} mJ beyond the '
                           f'cut-off {rating.energy * 1e3:g} mJ (+ one '
                           f'{STACK_PACKET * 1e3:g} mJ packet)')
            v_p = truth['voltage_p'][np.isfinite(truth['voltage_p'])]
            v_packet = STACK_PACKET / (STACK_CAPACITANCE_0 * rating.voltage)
            if _max_abs(v_p) > rating.voltage + v_packet:
                out.append(f'{label}: voltage across C_p {_max_abs(v_p):.1f} V beyond '
                           f'{rating.voltage:g} V (+ {v_packet:.1f} V, one packet)')
        if 'current' in samples:
            i = samples['current'][np.isfinite(samples['current'])]
            if _max_abs(i) > STACK_CURRENT_MAX:
                out.append(f'{label}: terminal current {_max_abs(i) * 1e3:.3f} mA beyond the '
                           f'converter\'s {STACK_CURRENT_MAX * 1e3:g} mA (I_m,max / n)')
    return out
