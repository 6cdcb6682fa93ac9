"""
The judgements of ``de_conform`` on synthetic observations (no ROS): a run of an ideal bench
passes every row, and each fault a driver can have fails the row that names it.
"""

import math

from de_bringup.conformance import obligations as ob
from de_bringup.conformance import observation as seen
import numpy as np
import pytest

FS, N = 1024.0, 32
T = N / FS  # s, one block
RATED = 2000.0
START_NS = 1_700_000_000 * 10**9  # a real-time bench's stamp of index 0


def block(k, level, *, probe=None, received=None, offset_ns=START_NS, first=None,
          stamp_shift=0, length=N):
    """Block k of an ideal bench at ``level`` V (with the probe's sine when given)."""
    first = k * N if first is None else first
    index = first + np.arange(length)
    data = np.full(length, float(level))
    if probe is not None:
        data += probe.amplitude * np.sin(2 * math.pi * probe.frequency * index / FS)
    return seen.Block(first_index=first, stamp_ns=offset_ns + round(first * 1e9 / FS) + stamp_shift,
                    sample_rate=FS, data=data, received=(k + 1) * T if received is None
                    else received)


def ideal_run(probe=None, lockstep=False, latency=1, follows_intruder=False, clips=True,
              watchdog_blocks=3, blocks=24):
    """
    The script of docs/DRIVER.md against a synthetic bench: per phase ``blocks`` blocks; the
    command answering block k applies from block k + ``latency``.
    """
    scale = RATED
    script = [('baseline', seen.BASELINE_LEVEL), ('step', seen.STEP_LEVEL),
              ('clip', seen.CLIP_LEVEL), ('commander', seen.COMMANDER_LEVEL)]
    obs = seen.Observation(lockstep=lockstep, rated_voltage=RATED, probe=probe,
                         watchdog_limit=0.2, watchdog_limit_source='test')
    commanded = {}  # block -> the level conform's command answering it asks for
    k = 0
    for name, fraction in script:
        obs.phases[name] = seen.Phase(name, fraction * scale, first_index=(k + 1) * N,
                                    start=(k + 1) * T - 1e-6)
        for _ in range(blocks):
            commanded[k] = fraction * scale
            k += 1
        obs.phases[name].end = k * T + 1e-6
    silence_from = k
    obs.phases['silence'] = seen.Phase('silence', math.nan, first_index=k * N,
                                     start=k * T + 2e-4)  # after the last command
    total = k + watchdog_blocks + 6
    obs.phases['silence'].end = (total + 1) * T
    level = 0.0
    offset = 0 if lockstep else START_NS
    for b in range(total):
        source = commanded.get(b - latency)
        if source is not None:
            level = source
            # clips True: at the rating less the probe; 'at_rating': the probe on top of it
            room = RATED - (probe.amplitude if probe is not None and clips is True else 0.0)
            if clips and abs(level) > room:  # the terminal within the rating, probe included
                level = math.copysign(room, level)
            if follows_intruder and obs.phases['commander'].first_index <= b * N:
                level = seen.INTRUDER_LEVEL * scale
        elif b >= silence_from + watchdog_blocks:
            level = 0.0
        obs.voltage.append(block(b, level, probe=probe, offset_ns=offset))
        obs.current.append(block(b, level * 1e-6, offset_ns=offset))
        obs.truth.append(seen.Truth(b * N + N - 1, (b + 1) * T, {
            'displacement': math.nan, 'strain': 0.0, 'force': math.nan, 'capacitance': 1e-9,
            'charge': 0.0, 'energy': 0.0, 'voltage_p': level}))
    obs.sent = [seen.Sent(time=(b + 1) * T + 1e-4, voltage=v, last_index=b * N + N - 1)
                for b, v in sorted(commanded.items())]
    obs.topic_types = {t: [ty] for t, ty in ob.CONTRACT_TYPES.items()}
    obs.command_subscribed = [ob.COMMAND_TYPE]
    obs.reliable = {'voltage': [True], 'current': [True], 'truth': [True]}
    return obs


def by_name(rows):
    return {r.obligation: r for r in rows}


def failed(rows):
    return {r.obligation for r in rows if r.status == ob.FAIL}


@pytest.mark.parametrize('lockstep', [False, True])
def test_an_ideal_bench_passes_every_row_in_the_order_of_the_table(lockstep):
    probe = seen.ProbeSine(32.0, 100.0)
    rows = ob.judge_all(ideal_run(probe=probe, lockstep=lockstep))
    assert [r.obligation for r in rows] == list(ob.OBLIGATIONS)
    assert failed(rows) == set()
    assert ob.exit_status(rows) == 0
    rows = by_name(rows)
    assert rows['cadence'].status == (ob.NA if lockstep else ob.PASS)
    assert rows['probe'].status == ob.PASS
    assert rows['truth'].measured == 'NaN: displacement, force'


def test_the_probe_averages_out_of_the_levels_over_whole_periods():
    probe = seen.ProbeSine(32.0, 100.0)  # one period per 32-sample block
    blocks = [block(k, 700.0, probe=probe) for k in range(4)]
    assert seen.levels(blocks, probe) == pytest.approx([700.0] * 4, abs=1e-9)
    probe = seen.ProbeSine(16.0, 100.0)  # two blocks per period: the first block alone
    levels = seen.levels([block(k, 700.0, probe=probe) for k in range(4)], probe)
    assert levels[1:] == pytest.approx([700.0] * 3, abs=1e-9)


def test_a_jittered_or_moving_stamp_fails_the_stamps_row():
    good = [block(k, 0.0) for k in range(20)]
    assert ob.judge_stamps(good, good, lockstep=False).status == ob.PASS
    late = [block(k, 0.0, stamp_shift=(3_000_000 if k == 7 else 0)) for k in range(20)]
    row = ob.judge_stamps(late, good, lockstep=False)
    assert row.status == ob.FAIL and '3.07 sample' in row.measured
    # lockstep: index 0 at time 0
    assert ob.judge_stamps(good, good, lockstep=True).status == ob.FAIL


def test_gaps_and_repeats_fail_the_continuity_row():
    stream = [block(k, 0.0) for k in range(10)]
    assert ob.judge_continuity(stream, stream).status == ob.PASS
    gap = stream[:4] + stream[5:]
    repeat = stream[:4] + [stream[3]] + stream[4:]
    row = ob.judge_continuity(gap, repeat)
    assert row.status == ob.FAIL
    assert row.measured.startswith('1 gap(s), 1 repeat(s)')


def test_current_blocks_with_another_stamp_or_length_are_unpaired():
    voltage = [block(k, 0.0) for k in range(10)]
    assert ob.judge_pairing(voltage, voltage).status == ob.PASS
    shifted = [block(k, 0.0, stamp_shift=1000) for k in range(10)]
    assert ob.judge_pairing(voltage, shifted).measured.startswith('10 of 10')
    shorter = voltage[:5] + [block(5, 0.0, length=N - 1)] + voltage[6:]
    assert ob.judge_pairing(voltage, shorter).status == ob.FAIL
    # a stream that ends one block before the other is not unpaired
    assert ob.judge_pairing(voltage, voltage[:-1]).status == ob.PASS


def test_cadence_is_blocks_per_wall_second_against_the_sample_clock():
    on_time = [block(k, 0.0) for k in range(50)]
    assert ob.judge_cadence(on_time, lockstep=False).status == ob.PASS
    slow = [block(k, 0.0, received=k * T * 1.1) for k in range(50)]
    row = ob.judge_cadence(slow, lockstep=False)
    assert row.status == ob.FAIL and row.measured.startswith('29.09 blocks/s')  # 32 / 1.1
    assert ob.judge_cadence(slow, lockstep=True).status == ob.NA
    # a stall of 10 blocks and the catch-up burst after it: on time
    stalled = [block(k, 0.0, received=(20 * T + 1e-4 * k) if 10 <= k < 20 else k * T)
               for k in range(60)]
    row = ob.judge_cadence(stalled, lockstep=False)
    assert row.status == ob.PASS and row.measured.startswith('32 blocks/s')


@pytest.mark.parametrize('lockstep, latency, status', [
    (True, 1, ob.PASS), (True, 2, ob.FAIL), (False, 2, ob.PASS), (False, 3, ob.FAIL)])
def test_a_command_applies_from_the_next_block(lockstep, latency, status):
    row = by_name(ob.judge_all(ideal_run(lockstep=lockstep, latency=latency)))
    assert row['command_latency'].status == status
    assert row['command_latency'].measured == f'block k+{latency}'


def test_latency_counts_published_blocks_so_a_gap_after_the_step_is_not_latency():
    obs = ideal_run(lockstep=True)
    answered = obs.phases['step'].first_index // N - 1
    gap = next(i for i, b in enumerate(obs.voltage) if b.first_index // N == answered + 1)
    del obs.voltage[gap], obs.current[gap]  # the block after the answered one never came
    rows = by_name(ob.judge_all(obs))
    assert rows['index_continuity'].status == ob.FAIL
    assert rows['command_latency'].status == ob.PASS


def test_a_bench_that_holds_the_last_command_fails_the_watchdog():
    obs = ideal_run(watchdog_blocks=10)  # safe after 10 blocks, 0.31 s: too late
    row = by_name(ob.judge_all(obs))['watchdog']
    assert row.status == ob.FAIL and row.measured.startswith('safe after 0.3')
    obs.phases['silence'].end = obs.phases['silence'].start + 5 * T  # the run saw no 0 V
    row = by_name(ob.judge_all(obs))['watchdog']
    assert row.status == ob.FAIL and row.measured.startswith('not safe within')
    assert row.measured.endswith('last level 700 V')
    # 0 V from the third block after the one the last command applied to: four blocks after
    # that command was sent, within 0.2 s
    row = by_name(ob.judge_all(ideal_run(watchdog_blocks=3)))['watchdog']
    assert row.status == ob.PASS
    assert float(row.measured.split()[2]) == pytest.approx(4 * T, abs=2e-3)


def test_the_clip_row_holds_the_terminal_within_the_rating_the_probe_included():
    probe = seen.ProbeSine(32.0, 100.0)
    rows = by_name(ob.judge_all(ideal_run(probe=probe)))
    assert rows['clip'].status == ob.PASS
    assert rows['clip'].measured == 'level 1900 V, peak 2000 V'
    assert failed(ob.judge_all(ideal_run(probe=probe, clips=False))) == {'clip'}
    # the command clipped at the rating with the probe on top: 2100 V at a 2000 V terminal
    at_rating = by_name(ob.judge_all(ideal_run(probe=probe, clips='at_rating')))['clip']
    assert at_rating.status == ob.FAIL and at_rating.measured == 'level 2000 V, peak 2100 V'
    assert by_name(ob.judge_all(ideal_run(clips='at_rating')))['clip'].status == ob.PASS
    obs = ideal_run()
    obs.rated_voltage = None
    assert by_name(ob.judge_all(obs))['clip'].status == ob.NA


def test_a_bench_that_follows_the_intruder_fails_one_commander_only():
    rows = ob.judge_all(ideal_run(follows_intruder=True))
    assert failed(rows) == {'one_commander'}
    measured = by_name(rows)['one_commander'].measured
    judged = int(measured.split()[0])
    assert judged > 10 and measured.startswith(f"{judged} of {judged} at the intruder's, 0 at")


def test_the_probe_amplitude_is_fitted_and_judged_within_ten_percent():
    expected = seen.ProbeSine(32.0, 100.0)
    assert by_name(ob.judge_all(ideal_run(probe=expected)))['probe'].status == ob.PASS
    weak = seen.ProbeSine(32.0, 50.0)
    obs = ideal_run(probe=weak)
    obs.probe = expected
    row = by_name(ob.judge_all(obs))['probe']
    assert row.status == ob.FAIL and row.measured == '50, 50, 50 V'
    absent = ideal_run()
    absent.probe = expected
    assert failed(ob.judge_all(absent)) == {'probe'}
    assert by_name(ob.judge_all(ideal_run()))['probe'].status == ob.NA


def test_shutdown_row_judges_the_last_block_after_the_stop():
    obs = ideal_run()
    assert by_name(ob.judge_all(obs))['shutdown'].status == ob.NA
    stop = obs.voltage[-5].received - 1e-6
    obs.shutdown = seen.Shutdown('kill -INT 1', stop, 0, publishers_left=True)
    assert by_name(ob.judge_all(obs))['shutdown'].status == ob.PASS  # the silence's 0 V
    obs.voltage.append(block(len(obs.voltage), 700.0))
    assert by_name(ob.judge_all(obs))['shutdown'].status == ob.FAIL


def test_energy_beyond_the_rating_fails_and_unmeasured_energy_is_not_applicable():
    truth = [seen.Truth(0, 0.0, {'energy': 0.026}), seen.Truth(1, 0.0, {'energy': 0.0285})]
    assert ob.judge_energy(truth, 0.027).status == ob.FAIL
    assert ob.judge_energy(truth[:1], 0.027).status == ob.PASS
    assert ob.judge_energy([seen.Truth(0, 0.0, {'energy': math.nan})], 0.027).status == ob.NA
    assert ob.judge_energy(truth, None).status == ob.NA


def test_topics_and_qos_rows_name_what_is_wrong():
    types = {t: [ty] for t, ty in ob.CONTRACT_TYPES.items()}
    assert ob.judge_topics(types, [ob.COMMAND_TYPE]).status == ob.PASS
    row = ob.judge_topics({**types, 'truth': []}, [])
    assert row.measured == 'truth not published; nothing subscribes command'
    row = ob.judge_qos({'voltage': [True], 'current': [True, False]})
    assert row.status == ob.FAIL and row.measured == 'best effort: current'


def test_watchdog_limits_come_from_the_bench_parameters():
    limit, _ = ob.watchdog_limit(True, T, {'lockstep_timeout': 1.0, 'safe_after_timeouts': 3},
                                 None)
    assert limit == pytest.approx(4.0)
    limit, why = ob.watchdog_limit(False, T, {'command_timeout': 0.0}, None)
    assert limit == pytest.approx(3.5 * T + ob.SLEW_ALLOWANCE_S)
    assert 'command_timeout' in why
    assert ob.watchdog_limit(False, T, None, None)[0] == seen.DEFAULT_WATCHDOG_LIMIT_S
    assert ob.watchdog_limit(True, T, {'command_timeout': 0.0}, 0.3) == (0.3, '--watchdog-limit')


def test_the_table_has_a_row_per_obligation_under_a_header():
    rows = ob.judge_all(ideal_run())
    lines = ob.table(rows).splitlines()
    assert lines[0].split() == ['obligation', 'status', 'measured', 'limit']
    assert [line.split()[0] for line in lines[1:]] == list(ob.OBLIGATIONS)
