"""The estimators' per-block steps without ROS: answers, held estimates, refusals, counts."""

from array import array
import math

import numpy as np
import pytest

from de_node_common.stamp_guard import BlockGuard
from de_self_sensing import ekf_setup
from de_models import stack as mat
from de_self_sensing.block_pairing import Block
from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
from de_self_sensing.dynamic_sensing_model import SensingModelTracker
from de_self_sensing.fft_block_step import FftBlockStep
from de_self_sensing.fft_estimator import FftEstimatorConfig
from de_self_sensing.fft_estimator import FftImpedanceEstimator
from de_self_sensing.sensing_model import CubicSensingModel
from de_models.stack import StackParameters


class Notes:
    """The counters and the log a step reports to: what a node's NodeStatus and logger get."""

    def __init__(self):
        self.counts, self.lines = {}, []

    def count(self, name, reason=''):
        self.counts[name] = self.counts.get(name, 0) + 1
        return self.counts[name]

    def _line(self, level):
        return lambda text, throttle_duration_sec=None: self.lines.append((level, text))

    def __getattr__(self, level):
        if level in ('info', 'warning', 'error'):
            return self._line(level)
        raise AttributeError(level)


def block(first, data, fs, stamp_ns=None):
    ns = round(first * 1e9 / fs) if stamp_ns is None else stamp_ns
    return Block(first, array('d', np.asarray(data, dtype=float)), fs, ns)


# -- the EKF's step ------------------------------------------------------------------------

FS, N, V0 = 20000.0, 20, 2000.0
SETTINGS = {'sample_rate': FS, 'implementation': 'unrolled', 'feedback': 'estimate',
            'initial_voltage': V0, 'max_stamp_step': 0.1, 'stamp_resync_count': 3,
            'max_block_samples': 65536, 'gap_charge_tolerance': 0.05,
            'measurement_noise': 4.0, 'zeta_low': 1e-3, 'zeta_high': 1.0,
            'zeta_switch_charge': 5e-6, 'min_charge': 0.3e-6}


def ekf_step(**changes):
    notes = Notes()
    step = ekf_setup.build_step({**SETTINGS, **changes}, StackParameters(), None,
                                count=notes.count, log=notes)
    return step, notes


def at_rest(n_blocks, seed=0):
    """Voltage and current of the charged stack at rest at V0: leakage current, 2 V noise."""
    prm = StackParameters()
    _, q0 = mat.rest_state(V0, prm)
    i = np.full(n_blocks * N, q0 / prm.tau_p)
    v = V0 + prm.r_s * i + 2.0 * np.random.default_rng(seed).standard_normal(i.size)
    return v.reshape(n_blocks, N), i.reshape(n_blocks, N)


def feed(step, k, v, i, current_first=False, stamp_ns=None):
    """One block pair at stream index k * N; the answer it completed."""
    vb, ib = block(k * N, v, FS, stamp_ns), block(k * N, i, FS, stamp_ns)
    if current_first:
        assert step.on_current(ib) is None
        return step.on_voltage(vb)
    assert step.on_voltage(vb) is None
    return step.on_current(ib)


def test_ekf_step_answers_each_pair_in_either_order():
    step, notes = ekf_step()
    v, i = at_rest(4)
    answers = [feed(step, k, v[k], i[k], current_first=k % 2 == 1) for k in range(4)]
    assert [a.last_index for a in answers] == [19, 39, 59, 79]
    assert [a.stamp_ns for a in answers] == [round((20 * k + 19) * 1e9 / FS) for k in range(4)]
    assert all(a.estimate is not None and math.isfinite(a.estimate.strain) for a in answers)
    assert step.blocks == 4 and step.refused == 0 and notes.counts == {}


def test_ekf_step_answers_a_bad_block_with_the_held_estimate():
    step, notes = ekf_step()
    v, i = at_rest(2)
    feed(step, 0, v[0], i[0])
    bad = v[1].copy()
    bad[3] = math.nan
    answer = feed(step, 1, bad, i[1])
    assert answer.last_index == 39 and answer.estimate is None  # the held one
    assert notes.counts == {'block_answered_held': 1}
    assert 'non-finite voltage or current samples' in notes.lines[-1][1]


def test_ekf_step_refuses_a_block_stamped_far_ahead_and_counts_the_gap():
    step, notes = ekf_step()
    v, i = at_rest(4)
    feed(step, 0, v[0], i[0])
    assert feed(step, 1, v[1], i[1], stamp_ns=10**14) is None  # not used, not answered
    assert notes.counts == {'stamp_refused': 1}
    answer = feed(step, 2, v[2], i[2])
    assert answer.last_index == 59 and step.gaps == 1
    assert notes.counts['stream_gap'] == 1


def test_ekf_step_refuses_a_live_change_it_cannot_run_with():
    step, _ = ekf_step()
    assert step.reconfigure(zeta_high=0.5) is None and step.filter.config.zeta_high == 0.5
    reason = step.reconfigure(zeta_low=2.0)
    assert 'zeta_low' in reason and step.config.zeta_low == 1e-3


def test_ekf_step_says_after_50_blocks_how_long_they_took():
    step, notes = ekf_step()
    v, i = at_rest(50)
    for k in range(50):
        feed(step, k, v[k], i[k])
        step.published()
    assert sum('the first 50 blocks (20 samples each' in text for _, text in notes.lines) == 1


def test_ekf_step_sensor_feedback_takes_the_laser_strain():
    step, _ = ekf_step(feedback='sensor')
    _, i = at_rest(2)
    assert step.on_truth(19, 0.01) is None
    answer = step.on_current(block(0, i[0], FS))
    assert answer.last_index == 19 and answer.estimate.strain == 0.01
    assert step.on_current(block(20, i[1], FS)) is None  # waits for its truth
    assert step.on_truth(39, 2.0).estimate is None  # not a strain < 1: held


def test_a_rest_state_cache_holding_nan_is_named_removed_and_solved_again(tmp_path,
                                                                          monkeypatch):
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path))
    prm = StackParameters()
    memo = mat.rest_state_memo(1234.0, prm)
    memo.write_text('nan nan\n')
    notes = Notes()
    eps0, q0 = ekf_setup.rest_state(1234.0, prm, notes)
    assert math.isfinite(eps0) and math.isfinite(q0)
    assert [level for level, _ in notes.lines] == ['warning']
    assert str(memo) in notes.lines[0][1] and "'nan nan'" in notes.lines[0][1]
    assert [float.fromhex(x) for x in memo.read_text().split()] == [eps0, q0]  # rewritten


# -- the FFT estimator's step --------------------------------------------------------------

TUBE_FS, C_TRUE, R_SERIES = 1024.0, 620e-12, 200e3


def rc_block(k, n=32, probe=100.0):
    """Voltage and current of a series RC under 1 kV + a 32 Hz probe, samples k .. k+n-1."""
    t = (k + np.arange(n)) / TUBE_FS
    w = 2 * np.pi * 32.0
    z = R_SERIES + 1 / (1j * w * C_TRUE)
    return 1000.0 + probe * np.sin(w * t), np.imag(probe / z * np.exp(1j * w * t))


def fft_step(max_hold=0.1):
    notes = Notes()
    model = DynamicSensingModel(static=CubicSensingModel(
        coefficients=(0.0, 1e-4, 0.0, 0.0), capacitance_ref=C_TRUE, capacitance_scale=10e-12,
        length=0.110), time_constants=(), gains=())
    step = FftBlockStep(FftImpedanceEstimator(FftEstimatorConfig(
        sample_rate=TUBE_FS, startup=True, block_steps=True)), None,
                        SensingModelTracker(model), model.length,
                        BlockGuard(1.0, 3, TUBE_FS), sample_rate=TUBE_FS, max_hold=max_hold,
                        max_block_samples=65536, count=notes.count, log=notes)
    return step, notes


def fft_feed(step, k, v, i, stamp_ns=None):
    assert step.on_voltage(block(k, v, TUBE_FS, stamp_ns)) is None
    return step.on_current(block(k, i, TUBE_FS, stamp_ns))


def test_fft_step_gives_capacitance_and_one_strain_per_block():
    step, _ = fft_step()
    answers = [fft_feed(step, 32 * b, *rc_block(32 * b)) for b in range(4)]
    assert [a.strain.last_index for a in answers] == [31, 63, 95, 127]
    caps = [c for a in answers for c in a.capacitances]
    assert caps and all(abs(c.capacitance / C_TRUE - 1) < 2e-3 for c in caps)
    last = answers[-1].strain
    assert last.stamp_ns == round(127 * 1e9 / TUBE_FS)
    assert last.strain == last.displacement / 0.110


def test_fft_step_holds_for_max_hold_then_answers_no_strain():
    step, notes = fft_step()
    for b in range(3):
        fft_feed(step, 32 * b, *rc_block(32 * b))
    held = [fft_feed(step, 32 * b, *rc_block(32 * b, probe=0.0)) for b in range(3, 8)]
    strains = [a.strain for a in held]
    assert [s is not None for s in strains] == [True, True, True, False, False]
    assert notes.counts['strain_not_published'] == 2 and notes.counts['estimate_held'] == 3


def test_fft_step_refuses_a_block_stamped_far_ahead():
    step, notes = fft_step()
    fft_feed(step, 0, *rc_block(0))
    assert fft_feed(step, 32, *rc_block(32), stamp_ns=10**14) is None
    assert notes.counts['stamp_refused'] == 1 and step.dropped == 1
    assert fft_feed(step, 64, *rc_block(64)).strain.last_index == 95


def test_ekf_step_reanchors_the_charge_after_lost_blocks_that_moved_it():
    # at rest at 1.5 kV, then 80 blocks lost while the stack was charged to 2.5 kV
    step, notes = ekf_step(initial_voltage=1500.0)
    prm = StackParameters()
    for k, volts in ((0, 1500.0), (85, 2500.0)):
        _, q = mat.rest_state(volts, prm)
        i = np.full(N, q / prm.tau_p)
        answer = feed(step, k, volts + prm.r_s * i, i)
    assert step.gaps == 1 and notes.counts['charge_reanchored'] == 1
    assert answer.estimate.charge == pytest.approx(q, rel=5e-3)
    assert any('charge re-anchored from the measured voltage after 1680 lost samples' in text
               for _, text in notes.lines)
