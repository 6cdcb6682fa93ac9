"""
The judgements of ``de_conform``: what a bench was seen to do, against docs/DRIVER.md (no ROS).

Each ``judge_*`` takes what the probe observed (:mod:`de_bringup.conformance.observation`) and
returns one :class:`Row` per driver obligation, so the rules are unit-tested on synthetic streams
and the node stays thin; :func:`judge_all` gives every row in :data:`OBLIGATIONS` order.
"""

from __future__ import annotations

from collections.abc import Iterable
from collections.abc import Sequence
import dataclasses
import math

import numpy as np

from de_bringup.conformance.observation import Block
from de_bringup.conformance.observation import block_length
from de_bringup.conformance.observation import DEFAULT_WATCHDOG_LIMIT_S
from de_bringup.conformance.observation import INTRUDER_LEVEL
from de_bringup.conformance.observation import levels
from de_bringup.conformance.observation import Observation
from de_bringup.conformance.observation import Phase
from de_bringup.conformance.observation import ProbeSine
from de_bringup.conformance.observation import Sent
from de_bringup.conformance.observation import settled
from de_bringup.conformance.observation import Shutdown
from de_bringup.conformance.observation import Truth
from de_bringup.conformance.observation import TRUTH_FIELDS

PASS, FAIL, NA = 'pass', 'FAIL', 'n/a'

SAFE_FRACTION = 0.05  # the safe level: |level| <= 5 % of the rated voltage
FOLLOW_FRACTION = 0.05  # a level follows a command within 5 % of the rated voltage
CLIP_MARGIN = 0.01  # levels beyond the rated voltage by more than 1 % fail the clip
PROBE_TOLERANCE = 0.10  # the probe's fitted amplitude within +-10 %
CADENCE_TOLERANCE = 0.05  # blocks per wall second within 5 % of sample_rate / block size
STEP_SHOWN = 0.5  # the latency step "shows" in a block whose mean moved half the step

SLEW_ALLOWANCE_S = 0.005  # s: the stage's slew to 0 V (our HVA: 2 kV in ~1.2 ms)
LOCKSTEP_GRACE_S = 1.0  # s wall beyond safe_after_timeouts * lockstep_timeout

CONTRACT_TYPES = {
    'voltage': 'de_interfaces/msg/SampleBlock',
    'current': 'de_interfaces/msg/SampleBlock',
    'truth': 'de_interfaces/msg/BenchTruth',
}
COMMAND_TYPE = 'de_interfaces/msg/ActuatorCommand'

# The rows in the order they are printed.
OBLIGATIONS = ('topics', 'qos', 'stamps', 'index_continuity', 'pairing', 'sample_rate',
               'cadence', 'command_latency', 'watchdog', 'clip', 'clip_energy',
               'one_commander', 'shutdown', 'probe', 'truth')


@dataclasses.dataclass(frozen=True)
class Row:
    """One obligation's verdict: ``status`` is :data:`PASS`, :data:`FAIL` or :data:`NA`."""

    obligation: str
    status: str
    measured: str
    limit: str
    detail: str = ''


# -- helpers -------------------------------------------------------------------------------
def _fmt(value: float, unit: str = 'V') -> str:
    return f'{value:.4g} {unit}'


def watchdog_limit(lockstep: bool, block_period: float, params: dict | None,
                   user_limit: float | None) -> tuple[float, str]:
    """The watchdog limit (s) and its source: ``user_limit``, else the bench's ``params``."""
    if user_limit is not None:
        return user_limit, '--watchdog-limit'
    if params and lockstep and {'lockstep_timeout', 'safe_after_timeouts'} <= params.keys():
        limit = params['safe_after_timeouts'] * params['lockstep_timeout'] + LOCKSTEP_GRACE_S
        return limit, (f'bench: safe_after_timeouts {params["safe_after_timeouts"]} x '
                       f'lockstep_timeout {params["lockstep_timeout"]:g} s + '
                       f'{LOCKSTEP_GRACE_S:g} s')
    if params and not lockstep and 'command_timeout' in params:
        timeout = params['command_timeout'] or 1.5 * block_period
        limit = timeout + 2.0 * block_period + SLEW_ALLOWANCE_S
        return limit, (f'bench: command_timeout {timeout:.3g} s + 2 block periods + '
                       f'{SLEW_ALLOWANCE_S * 1e3:g} ms slew')
    if lockstep:
        limit = 3 * 1.0 + LOCKSTEP_GRACE_S
        return limit, 'default for a lockstep bench (3 timeouts of 1 s + 1 s)'
    return DEFAULT_WATCHDOG_LIMIT_S, 'default for a real-time bench'


# -- the rows --------------------------------------------------------------------------------
def judge_topics(topic_types: dict[str, list[str]], command_subscribed: list[str]) -> Row:
    """voltage, current, truth published with the contract's types; command subscribed."""
    problems = []
    for topic, wanted in CONTRACT_TYPES.items():
        types = topic_types.get(topic, [])
        if not types:
            problems.append(f'{topic} not published')
        elif types != [wanted]:
            problems.append(f'{topic} is {", ".join(types)}')
    if not command_subscribed:
        problems.append('nothing subscribes command')
    elif command_subscribed != [COMMAND_TYPE]:
        problems.append(f'command subscribed as {", ".join(command_subscribed)}')
    limit = 'voltage, current: SampleBlock; truth: BenchTruth; command subscribed'
    return Row('topics', FAIL if problems else PASS, '; '.join(problems) or 'as the contract',
               limit)


def judge_qos(reliable: dict[str, list[bool]]) -> Row:
    """Every publisher of the bench's topics (and the command subscription) is reliable."""
    unreliable = [topic for topic, flags in reliable.items() if not all(flags)]
    if not any(reliable.values()):
        return Row('qos', NA, 'no endpoint seen', 'reliable', 'see the topics row')
    return Row('qos', FAIL if unreliable else PASS,
               f'best effort: {", ".join(unreliable)}' if unreliable else 'all reliable',
               'reliable (' + ', '.join(sorted(reliable)) + ')')


def judge_stamps(voltage: Sequence[Block], current: Sequence[Block], lockstep: bool) -> Row:
    """stamp(data[0]) = first_index / sample_rate + a constant offset, within one sample."""
    if not voltage or not current:
        return Row('stamps', NA, 'no blocks', '1 sample')
    worst = 0.0
    offsets = []
    for blocks in (voltage, current):
        fs = blocks[0].sample_rate
        offs = np.array([b.stamp_ns - round(b.first_index * 1e9 / fs) for b in blocks],
                        dtype=float)
        offsets.append(offs[0])
        worst = max(worst, float(np.max(np.abs(offs - offs[0]))) * fs / 1e9)
        if lockstep:
            worst = max(worst, float(np.max(np.abs(offs))) * fs / 1e9)
    fs = voltage[0].sample_rate
    ok = worst <= 1.0
    base = 'offset 0 (lockstep)' if lockstep else f'offset {offsets[0] / 1e9:.6f} s'
    return Row('stamps', PASS if ok else FAIL, f'{base}, off by up to {worst:.3g} sample(s)',
               '<= 1 sample', f'sample {1e3 / fs:.3g} ms')


def judge_continuity(voltage: Sequence[Block], current: Sequence[Block]) -> Row:
    """Each block's first_index is the previous one's + its length: no gaps, no repeats."""
    gaps = repeats = 0
    for blocks in (voltage, current):
        for prev, block in zip(blocks, blocks[1:]):
            if block.first_index > prev.last_index + 1:
                gaps += 1
            elif block.first_index < prev.last_index + 1:
                repeats += 1
    if not voltage:
        return Row('index_continuity', NA, 'no blocks', '0 gaps, 0 repeats')
    return Row('index_continuity', PASS if gaps == repeats == 0 else FAIL,
               f'{gaps} gap(s), {repeats} repeat(s) in {len(voltage) + len(current)} blocks',
               '0 gaps, 0 repeats')


def judge_pairing(voltage: Sequence[Block], current: Sequence[Block]) -> Row:
    """A voltage and a current block of each first_index, of one length and one stamp."""
    if not voltage or not current:
        return Row('pairing', NA, 'no blocks', '0 unpaired')
    by_v = {b.first_index: b for b in voltage}
    by_c = {b.first_index: b for b in current}
    low = max(min(by_v), min(by_c))
    high = min(max(by_v), max(by_c))
    indices = [i for i in sorted(by_v.keys() | by_c.keys()) if low <= i <= high]
    unpaired = 0
    for i in indices:
        v, c = by_v.get(i), by_c.get(i)
        if v is None or c is None or len(v.data) != len(c.data) or v.stamp_ns != c.stamp_ns:
            unpaired += 1
    return Row('pairing', PASS if unpaired == 0 and indices else FAIL,
               f'{unpaired} of {len(indices)} first_index(es) unpaired',
               '0 (same first_index, length and stamp)')


def judge_sample_rate(voltage: Sequence[Block], current: Sequence[Block]) -> Row:
    """One constant sample_rate, the same on both streams."""
    rates = sorted({b.sample_rate for b in (*voltage, *current)})
    if not rates:
        return Row('sample_rate', NA, 'no blocks', 'constant, equal')
    ok = len(rates) == 1 and rates[0] > 0.0
    return Row('sample_rate', PASS if ok else FAIL,
               ', '.join(f'{r:g}' for r in rates) + ' Hz', 'one value > 0 on both streams')


def judge_cadence(voltage: Sequence[Block], lockstep: bool) -> Row:
    """Real time: blocks per wall second within 5 % of nominal, on the arrivals' lower envelope."""
    if lockstep:
        return Row('cadence', NA, 'lockstep', '',
                   'a lockstep bench goes as fast as it is answered')
    if len(voltage) < 12:
        return Row('cadence', NA, f'{len(voltage)} blocks', '>= 12 blocks')
    expected = voltage[0].sample_rate / block_length(voltage)
    received = np.array([b.received for b in voltage])
    span = received[-1] - received[0]
    lateness = received - np.arange(len(received)) / expected
    third = len(received) // 3
    first = int(np.argmin(lateness[:third]))
    last = len(received) - third + int(np.argmin(lateness[-third:]))
    period = (received[last] - received[first]) / (last - first)
    rate = 1.0 / period if period > 0 else math.inf
    ok = abs(rate / expected - 1.0) <= CADENCE_TOLERANCE
    return Row('cadence', PASS if ok else FAIL, f'{rate:.4g} blocks/s over {span:.3g} s',
               f'{expected:.4g} +-{CADENCE_TOLERANCE:.0%}')


def judge_latency(voltage: Sequence[Block], baseline: Phase, step: Phase,
                  probe: ProbeSine | None, lockstep: bool) -> Row:
    """The step command answering block k shows in block k+1 (real time: or k+2)."""
    limit = 1 if lockstep else 2
    limit_text = f'block k+{limit}' + ('' if lockstep else ' (real time)')
    base = [lv for _, lv in settled(voltage, baseline, probe)]
    if not base:
        return Row('command_latency', NA, 'no settled baseline block', limit_text)
    start = float(np.median(base))
    answered = step.first_index - 1
    after = sorted((b for b in voltage if b.first_index > answered), key=lambda b: b.first_index)
    for k, block in enumerate(after, start=1):  # counted in blocks published: a gap is none
        moved = (float(np.mean(block.data)) - start) / (step.voltage - start)
        if moved >= STEP_SHOWN:
            return Row('command_latency', PASS if k <= limit else FAIL,
                       f'block k+{k}', limit_text,
                       f'step {start:.4g} -> {step.voltage:.4g} V answering index {answered}')
    return Row('command_latency', FAIL, 'the step never showed', limit_text,
               f'step {start:.4g} -> {step.voltage:.4g} V')


def judge_watchdog(voltage: Sequence[Block], silence: Phase, last: Sent,
                   limit: float, limit_source: str, scale: float,
                   probe: ProbeSine | None) -> Row:
    """After the last command the terminal is safe within the limit."""
    safe = SAFE_FRACTION * scale
    last_sent = last.time
    applied_to = last.last_index + block_length(voltage)
    limit_text = f'<= {limit:.3g} s ({limit_source}), |level| <= {safe:.4g} V'
    for block, level in zip(voltage, levels(voltage, probe)):
        if (last_sent < block.received <= silence.end and block.first_index > applied_to
                and abs(level) <= safe):
            delay = block.received - last_sent
            return Row('watchdog', PASS if delay <= limit else FAIL,
                       f'safe after {delay:.3g} s ({level:.3g} V)', limit_text)
    tail = [lv for b, lv in zip(voltage, levels(voltage, probe))
            if last_sent < b.received <= silence.end]
    seen = f'; last level {tail[-1]:.4g} V' if tail else ''
    waited = silence.end - last_sent if math.isfinite(silence.end) else math.nan
    return Row('watchdog', FAIL, f'not safe within {waited:.3g} s{seen}', limit_text)


def judge_clip(voltage: Sequence[Block], clip: Phase | None, rated: float | None,
               probe: ProbeSine | None) -> Row:
    """
    At 1.5x the rated voltage the terminal stays at or below the rating, the probe included:
    every settled sample within it (a driver with a probe clips commands at the rating less the
    probe amplitude; the level is shown).
    """
    if rated is None:
        return Row('clip', NA, 'no rated voltage', '',
                   'give --rated-voltage (or a bench node with rated_voltage)')
    judged = settled(voltage, clip, probe) if clip is not None else []
    if not judged:
        return Row('clip', NA, 'no settled block at 1.5x rated', f'{rated:.4g} V')
    level = max(abs(lv) for _, lv in judged)
    peak = max(float(np.max(np.abs(b.data))) for b, _ in judged)
    peak_limit = rated * (1.0 + CLIP_MARGIN)
    ok = peak <= peak_limit
    limit = f'peak <= {peak_limit:.4g} V' + (' (the probe included)' if probe is not None else '')
    return Row('clip', PASS if ok else FAIL, f'level {level:.4g} V, peak {peak:.4g} V', limit,
               f'commanded {clip.voltage:.4g} V')


def judge_energy(truth: Sequence[Truth], rated_energy: float | None) -> Row:
    """The stack: the true field energy never beyond the rated energy."""
    if rated_energy is None:
        return Row('clip_energy', NA, 'no rated energy', '')
    energies = [t.fields.get('energy', math.nan) for t in truth]
    energies = [e for e in energies if math.isfinite(e)]
    if not energies:
        return Row('clip_energy', NA, 'truth.energy not measured', f'{rated_energy:.3g} J')
    peak = max(energies)
    limit = rated_energy * (1.0 + CLIP_MARGIN)
    return Row('clip_energy', PASS if peak <= limit else FAIL, _fmt(peak * 1e3, 'mJ'),
               f'<= {limit * 1e3:.4g} mJ')


def judge_commander(voltage: Sequence[Block], phase: Phase | None, intruder: float,
                    scale: float, probe: ProbeSine | None) -> Row:
    """While an intruder commands, no settled block lies within 5 % of its voltage."""
    judged = settled(voltage, phase, probe) if phase is not None else []
    tol = FOLLOW_FRACTION * scale
    limit = f'0 blocks within {tol:.3g} V of the intruder\'s {intruder:.4g} V'
    if not judged:
        return Row('one_commander', NA, 'no settled block', limit)
    followed = sum(abs(lv - intruder) <= tol for _, lv in judged)
    conform = sum(abs(lv - phase.voltage) <= tol for _, lv in judged)
    return Row('one_commander', FAIL if followed else PASS,
               f'{followed} of {len(judged)} at the intruder\'s, {conform} at conform\'s '
               f'{phase.voltage:.4g} V', limit)


def fit_sine(blocks: Sequence[Block], frequency: float) -> float | None:
    """Sine amplitude at ``frequency`` over the longest run of ``blocks`` (None: < 2 periods)."""
    runs: list[list[Block]] = []
    for block in blocks:
        if runs and runs[-1][-1].last_index + 1 == block.first_index:
            runs[-1].append(block)
        else:
            runs.append([block])
    run = max(runs, key=lambda r: sum(len(b.data) for b in r), default=[])
    if not run:
        return None
    fs = run[0].sample_rate
    y = np.concatenate([np.asarray(b.data, dtype=float) for b in run])
    if len(y) < 2 * fs / frequency:
        return None
    index = run[0].first_index + np.arange(len(y))
    phase = 2.0 * math.pi * frequency * (index / fs)
    t = (index - index[0]) / fs
    basis = np.column_stack((np.ones_like(t), t, np.sin(phase), np.cos(phase)))
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return float(math.hypot(coef[2], coef[3]))


def judge_probe(voltage: Sequence[Block], phases: Iterable[Phase | None],
                probe: ProbeSine | None, why_not: str = '') -> Row:
    """The tube: the probing sine in ``voltage`` while the command is constant, +-10 %."""
    if probe is None:
        return Row('probe', NA, why_not or 'no probe expected', '',
                   'give --probe HZ:VOLTS (a tube bench node says its own)')
    low, high = probe.amplitude * (1 - PROBE_TOLERANCE), probe.amplitude * (1 + PROBE_TOLERANCE)
    limit = f'{low:.4g} .. {high:.4g} V at {probe.frequency:g} Hz'
    amplitudes = []
    for phase in phases:
        if phase is None:
            continue
        amplitude = fit_sine([b for b, _ in settled(voltage, phase, probe)], probe.frequency)
        if amplitude is not None:
            amplitudes.append(amplitude)
    if not amplitudes:
        return Row('probe', FAIL, 'no phase of two probe periods', limit,
                   'lengthen --duration-per-phase')
    ok = low <= float(np.median(amplitudes)) <= high
    return Row('probe', PASS if ok else FAIL,
               ', '.join(f'{a:.4g}' for a in amplitudes) + ' V', limit + ' (median)',
               'per constant-command phase; the median, so one phase disturbed by a '
               'stalled host does not decide')


def judge_shutdown(voltage: Sequence[Block], shutdown: Shutdown | None, scale: float,
                   probe: ProbeSine | None) -> Row:
    """After the stop command the last published blocks are at the safe level."""
    safe = SAFE_FRACTION * scale
    limit = f'last block |level| <= {safe:.4g} V'
    if shutdown is None:
        return Row('shutdown', NA, 'no --stop-command', limit)
    after = [lv for b, lv in zip(voltage, levels(voltage, probe)) if b.received >= shutdown.started]
    last = after[-1] if after else (levels(voltage, probe)[-1] if voltage else math.nan)
    left = 'publishers left' if shutdown.publishers_left else 'still publishing'
    ok = math.isfinite(last) and abs(last) <= safe
    return Row('shutdown', PASS if ok else FAIL,
               f'last block {last:.4g} V, {len(after)} block(s) after the stop, {left}', limit,
               f'stop command exit {shutdown.returncode}')


def judge_truth(truth: Sequence[Truth]) -> Row:
    """Informational: which BenchTruth fields the bench leaves NaN (always a pass)."""
    if not truth:
        return Row('truth', PASS, 'no truth message', 'informational')
    never = [f for f in TRUTH_FIELDS
             if all(not math.isfinite(t.fields.get(f, math.nan)) for t in truth)]
    sometimes = [f for f in TRUTH_FIELDS if f not in never
                 and any(not math.isfinite(t.fields.get(f, math.nan)) for t in truth)]
    measured = f'NaN: {", ".join(never) or "none"}'
    if sometimes:
        measured += f'; sometimes NaN: {", ".join(sometimes)}'
    return Row('truth', PASS, measured, 'informational', 'docs/DRIVER.md: optional fields')


def judge_all(obs: Observation, probe_why_not: str = '') -> list[Row]:
    """Every row, in :data:`OBLIGATIONS` order."""
    v, c, p = obs.voltage, obs.current, obs.phases
    end = p['shutdown'].start if 'shutdown' in p else math.inf
    before_stop = [b for b in v if b.received < end]
    silence = p.get('silence')
    conform_sent = [s for s in obs.sent if silence is None or s.time < silence.start]
    rows = [
        judge_topics(obs.topic_types, obs.command_subscribed),
        judge_qos(obs.reliable),
        judge_stamps(v, c, obs.lockstep),
        judge_continuity(v, c),
        judge_pairing(v, c),
        judge_sample_rate(v, c),
        judge_cadence(before_stop, obs.lockstep),
    ]
    if 'baseline' in p and 'step' in p:
        rows.append(judge_latency(v, p['baseline'], p['step'], obs.probe, obs.lockstep))
    else:
        rows.append(Row('command_latency', NA, 'phase not run', ''))
    if silence is not None and conform_sent:
        rows.append(judge_watchdog(before_stop, silence, conform_sent[-1], obs.watchdog_limit,
                                   obs.watchdog_limit_source, obs.scale, obs.probe))
    else:
        rows.append(Row('watchdog', NA, 'phase not run', ''))
    rows += [
        judge_clip(v, p.get('clip'), obs.rated_voltage, obs.probe),
        judge_energy(obs.truth, obs.rated_energy),
        judge_commander(v, p.get('commander'), INTRUDER_LEVEL * obs.scale, obs.scale, obs.probe),
        judge_shutdown(v, obs.shutdown, obs.scale, obs.probe),
        judge_probe(v, (p.get('baseline'), p.get('step'), p.get('clip')), obs.probe,
                    probe_why_not),
        judge_truth(obs.truth),
    ]
    return rows


def exit_status(rows: Iterable[Row]) -> int:
    """1 when a row failed, else 0."""
    return 1 if any(r.status == FAIL for r in rows) else 0


def table(rows: Sequence[Row]) -> str:
    """The rows as an aligned text table: obligation, status, measured, limit."""
    head = ('obligation', 'status', 'measured', 'limit')
    cells = [head] + [(r.obligation, r.status, r.measured, r.limit) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(3)]
    return '\n'.join('  '.join(cell.ljust(w) for cell, w in zip(row[:3], widths)) + '  ' + row[3]
                     for row in cells)
