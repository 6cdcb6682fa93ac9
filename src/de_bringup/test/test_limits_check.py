"""
limits_check: hardware limits and non-finite values, judged from a bag alone.

Small bags written with rosbags (``de_rosbag.writer.BagWriter``) hold one bench run each;
every case changes one thing in a clean run and expects exactly the violation it names (or
none). Three graph runs (bench + constant_command + load_profile) judge the flyback's rated
envelope on a load release and its over-voltage protection on a rising tensile load
end to end.

Bags that break a limit on purpose are written outside pytest's basetemp: the session's own
check of every recorded bag (root ``conftest.py``) must not see them.
"""

import dataclasses
import json
import math
from pathlib import Path
import tempfile

import numpy as np
import pytest

from de_bringup.analysis import limits as lc
from de_bringup.analysis.series import read_series
from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore

NAN, INF = math.nan, math.inf
TYPES = {'/voltage': 'SampleBlock', '/current': 'SampleBlock', '/truth': 'BenchTruth',
         '/command': 'ActuatorCommand', '/strain': 'StrainEstimate'}
# Messages are built and serialised with rosbags (rclpy's serialize_message of a
# StrainEstimate with an empty covariance appends 4 bytes that rosbags refuses to read).
STORE = make_typestore()


def serialize(name: str, stamp_ns: int, **fields) -> bytes:
    """CDR bytes of a de_interfaces message ``name`` stamped ``stamp_ns``."""
    time_cls = STORE.types['builtin_interfaces/msg/Time']
    header = STORE.types['std_msgs/msg/Header'](
        stamp=time_cls(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id='')
    for key in ('data', 'covariance'):
        if key in fields:
            fields[key] = np.asarray(fields[key], dtype=np.float64)
    msgtype = f'de_interfaces/msg/{name}'
    return STORE.serialize_cdr(STORE.types[msgtype](header=header, **fields), msgtype)


@pytest.fixture
def scratch():
    """A directory outside basetemp (module docstring), removed after the test."""
    with tempfile.TemporaryDirectory(prefix='de_limits_') as path:
        yield Path(path)


@dataclasses.dataclass
class Run:
    """One bench run of ``n`` blocks of 4 samples, as lists of messages per topic."""

    rate: float
    voltage: list
    current: list
    truth: list
    command: list
    strain: list


def stack_run(n=5) -> Run:
    """A clean stack/flyback run: 2 kV, 1.9 mA, 12 mJ, POWER +1 at 8 A, an EKF estimate."""
    blocks = [np.full(4, 2000.0) for _ in range(n)]
    return Run(
        rate=lc.STACK_RATE,
        voltage=blocks,
        current=[np.full(4, 1.9e-3) for _ in range(n)],
        truth=[dict(displacement=1e-4, strain=0.01, force=2.5, capacitance=6.1e-9,
                    charge=12.1e-6, energy=12.0e-3, voltage_p=1990.0) for _ in range(n)],
        command=[dict(mode=1, power=1, peak_current=8.0, voltage=0.0) for _ in range(n)],
        strain=[dict(displacement=1e-4, strain=0.01, strain_rate=0.1, load_force=0.0,
                     charge=12.1e-6, energy=12.0e-3, capacitance=6.1e-9,
                     covariance=[1e-6] * 16) for _ in range(n)])


def tube_run(n=5) -> Run:
    """A clean tube/HVA run: 1 kV commanded, the FFT estimator (no load cell, no charge)."""
    return Run(
        rate=lc.TUBE_RATE,
        voltage=[np.full(4, 1000.0) for _ in range(n)],
        current=[np.full(4, 1e-6) for _ in range(n)],
        truth=[dict(displacement=3e-4, strain=3e-4 / 0.11, force=NAN,
                    capacitance=(1.0 + 0.01 * k) * 1e-9, charge=1e-6, energy=5e-4,
                    voltage_p=1000.0) for k in range(n)],
        command=[dict(mode=0, power=0, peak_current=0.0, voltage=1000.0) for _ in range(n)],
        strain=[dict(displacement=3e-4, strain=3e-4 / 0.11, strain_rate=NAN, load_force=NAN,
                     charge=NAN, energy=NAN, capacitance=1e-9, covariance=[])
                for _ in range(n)])


def rc_run(n=5) -> Run:
    """A clean RC reference run at the default 1024 Hz: no mechanics, no estimator."""
    return Run(
        rate=1024.0,
        voltage=[np.full(4, 100.0) for _ in range(n)],
        current=[np.full(4, 1e-7) for _ in range(n)],
        truth=[dict(displacement=NAN, strain=NAN, force=NAN, capacitance=1e-9, charge=1e-7,
                    energy=5e-6, voltage_p=100.0) for _ in range(n)],
        command=[dict(mode=0, power=0, peak_current=0.0, voltage=100.0) for _ in range(n)],
        strain=[])


def write(path: Path, run: Run, bench: dict | None = None, ns: str = '') -> Path:
    """
    The bag of ``run``; ``bench``: the recorder's custom_data bench (parameters); ``ns``: the
    rig's namespace (``/act1``: topics ``/act1/voltage``, ...).
    """
    return write_rigs(path, {ns: run}, bench)


def write_rigs(path: Path, rigs: dict[str, Run], bench: dict | None = None) -> Path:
    """One bag of the run of each rig: namespace -> its run."""
    writer = BagWriter(path, 'mcap', STORE)
    if bench is not None:
        writer.set_custom_data('bench', json.dumps(bench))
    for ns, run in rigs.items():
        for topic, name in TYPES.items():
            if getattr(run, topic[1:]):
                writer.add_topic(ns + topic, f'de_interfaces/msg/{name}')
    for ns, run in rigs.items():
        for k in range(len(run.voltage)):
            t = k * 4_000_000
            for topic in ('/voltage', '/current'):
                writer.write(ns + topic, t, serialize('SampleBlock', t, first_index=4 * k,
                                                      sample_rate=run.rate,
                                                      data=getattr(run, topic[1:])[k]))
            for topic in ('/truth', '/command', '/strain'):
                rows = getattr(run, topic[1:])
                if rows:
                    writer.write(ns + topic, t, serialize(TYPES[topic], t, last_index=4 * k + 3,
                                                          **rows[k]))
    writer.close()
    return path


def _set(rows, k, **values):
    rows[k] = {**rows[k], **values}


def _change(name, make, topic, k, expected, **values):
    """A case that sets ``values`` in message ``k`` of ``topic`` (truth, command, strain)."""
    return (name, make, lambda r: _set(getattr(r, topic), k, **values), expected)


# (name, run, change, the violation expected: a fragment of the one line, or None)
CASES = [
    ('stack clean', stack_run, None, None),
    ('tube clean', tube_run, None, None),
    ('rc clean', rc_run, None, None),
    # stack limits: 27 mJ / 3 kV within one 10 A packet (0.3 mJ, 16.7 V); 4.02 mA (10 A / n)
    _change('stack energy 27.2 mJ', stack_run, 'truth', 2, None, energy=27.2e-3),
    _change('stack energy 27.5 mJ', stack_run, 'truth', 2,
            'field energy 27.500 mJ beyond the cut-off 27 mJ', energy=27.5e-3),
    _change('stack v_p 3010 V', stack_run, 'truth', 1, None, voltage_p=3010.0),
    _change('stack v_p 3020 V', stack_run, 'truth', 1, 'voltage across C_p 3020.0 V beyond 3000 V',
            voltage_p=3020.0),
    ('stack current 2.5 mA', stack_run, lambda r: r.current.__setitem__(3, np.full(4, -2.5e-3)),
     None),
    ('stack current 6 mA', stack_run, lambda r: r.current.__setitem__(3, np.full(4, -6e-3)),
     'terminal current 6.000 mA beyond the converter\'s 4.01606 mA'),
    # non-finite samples
    ('voltage sample NaN', stack_run, lambda r: r.voltage[1].__setitem__(2, NAN),
     '1 non-finite value in the voltage samples'),
    ('current sample inf', tube_run, lambda r: r.current[4].__setitem__(0, -INF),
     '1 non-finite value in the current samples'),
    # commands: the field the mode uses
    _change('VOLTAGE command NaN', tube_run, 'command', 2, 'in command.voltage (mode VOLTAGE)',
            voltage=NAN),
    _change('POWER command, unused voltage NaN', stack_run, 'command', 2, None, voltage=NAN),
    ('POWER command, peak current inf', stack_run,
     lambda r: _set(r.command, 0, peak_current=INF), 'in command.peak_current (mode POWER)'),
    _change('POWER command, power 2', stack_run, 'command', 0, 'command.power outside -1 / 0 / +1',
            power=2),
    _change('unknown mode', stack_run, 'command', 0, 'command mode [7]', mode=7),
    # truth: every field, except what the bench does not measure
    _change('stack load cell NaN', stack_run, 'truth', 4, 'in truth.force (stack bench)',
            force=NAN),
    _change('stack energy NaN', stack_run, 'truth', 4, 'in truth.energy (stack bench)',
            energy=NAN),
    _change('tube laser NaN', tube_run, 'truth', 3, 'in truth.displacement (tube bench)',
            displacement=NAN),
    _change('tube charge inf', tube_run, 'truth', 3, 'in truth.charge (tube bench)', charge=INF),
    _change('rc voltage_p NaN', rc_run, 'truth', 0, 'in truth.voltage_p (rc bench)',
            voltage_p=NAN),
    # estimates
    _change('EKF strain NaN', stack_run, 'strain', 1, 'in strain.strain (always estimated)',
            strain=NAN),
    _change('FFT capacitance inf', tube_run, 'strain', 1,
            'in strain.capacitance (always estimated)', capacitance=INF),
    _change('EKF load NaN', stack_run, 'strain', 3, 'in strain.load_force', load_force=NAN),
    _change('EKF covariance NaN', stack_run, 'strain', 3,
            'non-finite covariance in 1 strain estimate', covariance=[NAN] * 16),
    _change('FFT strain rate inf', tube_run, 'strain', 0, 'in strain.strain_rate',
            strain_rate=INF),
    ('sensor-based EKF: no strain rate, no covariance', stack_run,
     lambda r: [_set(r.strain, k, strain_rate=NAN, load_force=NAN, covariance=[])
                for k in range(5)], None),
    ('energy estimated, then NaN', stack_run,
     lambda r: [_set(r.strain, k, energy=NAN, covariance=[]) for k in (3, 4)],
     'strain.energy NaN in 2 of 5 estimates'),
]


@pytest.mark.parametrize(('name', 'make', 'change', 'expected'), CASES,
                         ids=[c[0] for c in CASES])
def test_one_change_gives_exactly_its_violation(scratch, name, make, change, expected):
    run = make()
    if change is not None:
        change(run)
    found = lc.check_bag(write(scratch / 'bag', run))
    if expected is None:
        assert found == []
    else:
        assert len(found) == 1 and expected in found[0], found


@pytest.mark.parametrize(('name', 'make', 'change', 'expected'), CASES,
                         ids=[c[0] for c in CASES])
def test_a_rig_recorded_in_a_namespace_is_judged_as_at_the_root(scratch, name, make, change,
                                                                 expected):
    run = make()
    if change is not None:
        change(run)
    found = lc.check_bag(write(scratch / 'bag', run, ns='/act1'))
    if expected is None:
        assert found == []
    else:
        assert len(found) == 1 and expected in found[0], found
        assert found[0].startswith(f'{scratch / "bag"} /act1: '), found


def test_each_rig_of_a_bag_is_judged(scratch):
    # two rigs in one bag: the clean one passes, the other's violation is named with its rig
    hot = stack_run()
    _set(hot.truth, 2, energy=27.5e-3)
    bag = write_rigs(scratch / 'bag', {'/act1': stack_run(), '/act2': hot})
    assert lc.rigs(bag) == ['/act1', '/act2']
    found = lc.check_bag(bag)
    assert len(found) == 1 and found[0].startswith(f'{bag} /act2: field energy'), found


def test_several_violations_are_all_reported(scratch):
    run = stack_run()
    _set(run.truth, 0, energy=40e-3, voltage_p=3500.0, force=NAN)
    found = lc.check_bag(write(scratch / 'bag', run))
    assert len(found) == 3 and all(line.startswith(str(scratch)) for line in found)


def test_a_bag_without_voltage_is_not_a_bench_run(scratch):
    run = stack_run()
    run.truth[0]['energy'] = 1.0
    writer = BagWriter(scratch / 'bag', 'mcap', STORE)
    writer.add_topic('/truth', 'de_interfaces/msg/BenchTruth')
    writer.write('/truth', 0, serialize('BenchTruth', 0, last_index=3, **run.truth[0]))
    writer.close()
    assert lc.check_bag(scratch / 'bag') == []


def test_the_limits_are_the_converters():
    from de_hw_sim.flyback import FlybackConfig
    from de_models.stack import StackParameters

    fly = FlybackConfig()
    assert lc.STACK_ENERGY_MAX == pytest.approx(fly.max_energy, rel=1e-12)
    assert lc.STACK_VOLTAGE_MAX == fly.max_voltage
    assert lc.STACK_PEAK_CURRENT_MAX == fly.max_peak_current == fly.protection_peak_current
    assert lc.STACK_TURNS_RATIO == fly.turns_ratio
    assert lc.STACK_PACKET == pytest.approx(fly.packet_energy(fly.max_peak_current))
    assert lc.STACK_CAPACITANCE_0 == StackParameters().c_p0
    assert lc.STACK_CURRENT_MAX == pytest.approx(10.0 / 2490.0)  # I_m,max / n
    assert lc.STACK_VOLTAGE_LIMIT == pytest.approx(3016.67, abs=0.01)


# -- the protection through the graph ---------------------------------------------------------

RELEASE = 0.03  # s: the load goes from -50 N to 0 from here on


def _release_run(bag: Path, step_times: list[float], step_values: list[float],
                 initial: float = -50.0) -> None:
    from de_bringup.graph.spec import NodeSpec
    from de_bringup.graph.runner import run
    from de_bringup.graph.spec import RunSpec

    nodes = (
        NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                           'sample_rate': 20000.0, 'block_size': 20, 'seed': 0,
                           'lockstep_timeout': 5.0}),
        NodeSpec('constant_command', {'mode': 1, 'power': 1, 'peak_current': 8.0}),
        NodeSpec('load_profile', {'initial': initial, 'step_times': step_times,
                                  'step_values': step_values}))
    result = run(RunSpec(nodes=nodes, duration=0.06, bag=bag), log=lambda _: None)
    assert not result.interrupted and result.counts['/truth'] == 60


@pytest.mark.ros
def test_a_load_released_over_20_ms_stays_within_the_limits(tmp_path):
    # POWER +1 at 8 A under -50 N to the rated envelope (the charge that holds 27 mJ
    # on C_p0), the load released in 20 steps of 2.5 N, one per 1 ms block; before the
    # envelope it charged to the 27 mJ cut-off (without the protection: 41.8 mJ, 3.52 kV)
    times = [RELEASE + 1e-3 * k for k in range(20)]
    values = [-50.0 * (1.0 - (k + 1) / 20.0) for k in range(20)]
    bag = tmp_path / 'release_ramp'
    _release_run(bag, times, values)
    assert lc.check_bag(bag) == []
    truth = read_series(bag, 'truth', ['energy', 'charge'])
    q_safe = math.sqrt(2.0 * lc.STACK_CAPACITANCE_0 * lc.STACK_ENERGY_MAX)
    assert truth['charge'][:30].max() == pytest.approx(q_safe, rel=1e-3)  # at the envelope
    assert truth['energy'][:30].max() < 0.65 * lc.STACK_ENERGY_MAX  # 16.2 mJ compressed


@pytest.mark.ros
def test_a_step_release_stays_within_the_limits(scratch):
    # A reported case: -50 N released at once. Before the rated envelope it
    # overshot from the cut-off (33.4 mJ / 3.09 kV at the block ends) and the check said so;
    # now the released stack holds at most the rated charge on C_p0.
    bag = scratch / 'release_step'
    _release_run(bag, [RELEASE], [0.0])
    assert lc.check_bag(bag) == []
    truth = read_series(bag, 'truth', ['energy', 'voltage_p'])
    assert truth['energy'].max() <= lc.STACK_ENERGY_MAX


@pytest.mark.ros
def test_a_rising_tensile_load_overshoots_and_the_check_says_so(scratch):
    # 10 N of tension (C_p < C_p0), charged to the 3 kV cut-off, then 40 N at once: C_p falls
    # at constant charge faster than the protection's ~7 W at 10 A can follow, v_p passes the
    # cut-off, the protection brings it back, and the check reports what crossed the limit.
    bag = scratch / 'tension_step'
    _release_run(bag, [RELEASE], [40.0], initial=10.0)
    found = lc.check_bag(bag)
    assert any('voltage across C_p' in f for f in found)
    truth = read_series(bag, 'truth', ['energy', 'voltage_p'])
    assert truth['voltage_p'].max() > lc.STACK_VOLTAGE_LIMIT
    later = truth["t"] > RELEASE + 10e-3  # the load applies one block late
    assert truth['voltage_p'][later].max() <= lc.STACK_VOLTAGE_LIMIT


# -- the bench's identity and ratings as recorded -------------------------------

STACK_10K = {'transducer': 'stack', 'power_stage': 'flyback', 'sample_rate': 10000.0,
             'rated_voltage': 3000.0, 'rated_energy': 0.027}


def test_a_stack_bag_at_another_rate_is_judged_as_the_stack_it_records(scratch):
    run = dataclasses.replace(stack_run(), rate=10000.0)
    _set(run.truth, 2, energy=45e-3)
    # guessed from the rate, it passed as a tube; recorded, it is the stack it was
    assert lc.check_bag(write(scratch / 'guessed', run)) == []
    found = lc.check_bag(write(scratch / 'recorded', run, STACK_10K))
    assert len(found) == 1 and 'field energy 45.000 mJ beyond the cut-off 27 mJ' in found[0]


def test_a_lowered_rating_is_the_limit(scratch):
    run = stack_run()  # 12 mJ and 1990 V across C_p
    lowered = {**STACK_10K, 'sample_rate': 20000.0, 'rated_energy': 0.01,
               'rated_voltage': 1500.0}
    found = lc.check_bag(write(scratch / 'lowered', run, lowered))
    assert len(found) == 2, found
    assert 'field energy 12.000 mJ beyond the cut-off 10 mJ' in found[0]
    assert 'voltage across C_p 1990.0 V beyond 1500 V' in found[1]
    tube = {'transducer': 'tube', 'power_stage': 'hva', 'sample_rate': 1024.0,
            'rated_voltage': 800.0}  # the 1 kV command of tube_run beyond a lab's 800 V
    found = lc.check_bag(write(scratch / 'tube', tube_run(), tube))
    assert found == [f'{scratch / "tube"}: terminal voltage 1000.0 V beyond the rated 800 V '
                     '(the probe included)',
                     f'{scratch / "tube"}: command 1000.0 .. 1000.0 V outside the '
                     "actuator's 0-800 V"]


def test_the_recorder_keeps_the_benchs_identity_and_ratings(tmp_path):
    from de_rosbag.opening import bag_custom_data
    from de_bringup.graph.spec import NodeSpec
    from de_bringup.graph.runner import run
    from de_bringup.graph.spec import RunSpec

    bag = tmp_path / 'stack'
    nodes = (NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                                'sample_rate': 10000.0, 'block_size': 20,
                                'rated_energy': 0.02}),
             NodeSpec('constant_command', {'mode': 1, 'power': 1, 'peak_current': 4.0}))
    result = run(RunSpec(nodes=nodes, duration=1.0, bag=bag), log=lambda _: None)
    assert not result.interrupted
    assert json.loads(bag_custom_data(bag)['bench']) == {
        'transducer': 'stack', 'power_stage': 'flyback', 'sample_rate': 10000.0,
        'rated_voltage': 3000.0, 'rated_energy': 0.02}
    rating = lc.bench_rating(bag, 10000.0, None)
    assert (rating.kind, rating.energy, rating.recorded) == ('stack', 0.02, True)
    assert lc.check_bag(bag) == []  # charged for 1 s at 4 A: held at the lowered 20 mJ
    energy = read_series(bag, 'truth', ['energy'])['energy']
    assert 0.019 < energy.max() <= 0.02 + lc.STACK_PACKET
