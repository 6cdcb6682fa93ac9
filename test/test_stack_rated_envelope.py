"""
A released compressive load stays within the stack's rating (27 mJ / 3 kV).

The real graph (bench on the flyback at 20 kHz, 1-sample blocks, EKF, SMC, a constant ENERGY
setpoint of 26 mJ, load_profile) with the stack compressed by -80 N, charged to what the rated
envelope allows, then released at once: the case of the issue that peaked at 41.0 mJ /
3.33 kV before the envelope (converter: never charge beyond q_safe = sqrt(2 C_p0 U_max);
SMC: no charging packet past the same bound for its energy_max). Every sample of the truth is
judged against the rating plus one energy packet at the protection's 10 A (Delta U_max =
L_m I^2 / 2 = 0.3 mJ, stack Eq. 5) and the voltage that packet moves at 3 kV on 6 nF.
"""

import math

import numpy as np
import pytest

from de_bringup.analysis import stack as sa
from de_bringup.scenarios.run import run_scenario
from de_bringup.scenarios.spec import NodeSpec
from de_bringup.scenarios.spec import Scenario
from de_hw_sim.flyback import FlybackConfig

pytestmark = pytest.mark.ros

RATED = FlybackConfig()
PACKET = RATED.packet_energy(RATED.max_peak_current)  # J, 0.3 mJ at 10 A
C_P0 = 6.0e-9  # F, Table 1
RELEASE = 0.03  # s
Q_SAFE = math.sqrt(2.0 * C_P0 * RATED.max_energy)  # C, the rated envelope (18 uC)


def _peaks(bag):
    run = sa.read_run(bag)
    t, e, v = run.truth['t'], run.truth['energy'], run.truth['voltage_p']
    before = (t > RELEASE - 5e-3) & (t < RELEASE)
    return {'energy_before': float(e[before].mean()), 'energy_peak': float(e.max()),
            'voltage_peak': float(v.max()), 'energy_end': float(e[-1]),
            'charge_peak': float(run.truth['charge'].max())}


def test_a_compressive_load_released_at_once_stays_within_one_packet_of_the_rating(tmp_path):
    scenario = Scenario(
        name='stack_release_rated_envelope',
        description='26 mJ ENERGY setpoint under -80 N, released at once at 30 ms',
        nodes=(NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                                  'sample_rate': 20000.0, 'block_size': 1, 'seed': 0,
                                  'lockstep_timeout': 5.0}),
               NodeSpec('setpoint_waveform', {'quantity': 4, 'shape': 'constant',
                                              'value': 0.026, 'period': 5.0e-5,
                                              'lead': 2.0e-4}),
               NodeSpec('ekf_estimator', {}),
               NodeSpec('smc_controller', {'energy_max': 0.027}),
               NodeSpec('load_profile', {'initial': -80.0, 'step_times': [RELEASE],
                                         'step_values': [0.0]})),
        duration=0.045, evaluate=_peaks)
    result, document = run_scenario(scenario, bag=tmp_path / scenario.name, log=lambda _: None)
    assert not result.interrupted
    m = document['metrics']
    # compressed, the loop held far less than 26 mJ: the released charge is bounded
    assert m['energy_before'] < 0.7 * 26e-3
    assert m['charge_peak'] <= Q_SAFE * (1.0 + 1e-9)
    # before the envelope: 41.0 mJ / 3.33 kV, 3.65 ms above 27 mJ
    assert m['energy_peak'] <= RATED.max_energy + PACKET
    assert m['voltage_peak'] <= RATED.max_voltage + PACKET / (C_P0 * RATED.max_voltage)
    assert np.isfinite(m['energy_end'])
