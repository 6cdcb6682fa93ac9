"""
The ROS-free replica of the stack's closed energy loop (replica/stack_loop) against the graph.

``de_identify converter`` fits the flyback's turns ratio on the replica, so the replica must be
the graph: the same truth, estimate and command series, sample for sample, from the same
scenario parameters. Held to a short graph run here (both estimators) and to the full-length
graph numbers of ``./de reproduce`` at the turns ratio they were run with.

The series are compared bit for bit: the replica calls the nodes' own cores (bench, EKF,
controller, feed-forward, setpoint queue) on the same machine, so both run the same machine
code on the same inputs, and a bag stores float64 unchanged. The full-length numbers were
recorded on one machine and are held to a tolerance: on numpy's AVX-512, AVX2 and baseline
kernels the loop's series are the same bits and the analysis (the Bode fit's powers and
logarithms, the -3 dB interpolation) moves the cut-off by 1.1e-15 (relative); with the C
library's non-FMA exp / log / pow (``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA``, an older
CPU's) the loop's charge and energy move by up to 3e-14 and the cut-off by 2.7e-15, the energy
spread not at all.
"""

import numpy as np
import pytest

from de_bringup.analysis import stack as sa
from de_bringup.graph.spec import NodeSpec
from de_bringup.replica import stack_loop as sl
from de_bringup.scenarios.run import run_scenario
from de_bringup.scenarios.stack_energy import fig8_energy_steps
from de_bringup.scenarios.stack_energy import fig9_energy_sweep
from de_hw_sim.flyback import FlybackConfig

# The graph's numbers (result.json of ./de reproduce, 2026-12-22 02:39, turns ratio 2000).
GRAPH_N = 2000.0
GRAPH_FIG8_3PC_EKF_ENERGY_STD = 0.002847641657672931  # mJ
GRAPH_FIG9_2PC4_SENSOR_CUTOFF = 269.979206169857  # Hz

SHORT = {
    # 6.75 mJ then 12 mJ from 6 ms, blocked, self-sensing 3PC: 12 ms at 1-sample blocks
    'fig8_3pc_ekf': fig8_energy_steps('3pc', 'ekf', duration=0.012, window=(0.01, 0.012),
                                      steps=(0.0, 0.006), energies=(6.75e-3, 12.0e-3)),
    # the first 30 ms of a 12 +- 2 mJ sweep, free, sensor-based 2PC 8 A
    'fig9_2pc8_sensor': fig9_energy_sweep('2pc8', 'sensor', f0=100.0, f1=1500.0, sweep=0.03,
                                          settle=0.01),
}


@pytest.mark.ros
@pytest.mark.parametrize('key', sorted(SHORT))
def test_a_graph_run_and_the_replica_give_the_same_series(key, tmp_path):
    scenario = SHORT[key]
    result, _ = run_scenario(scenario, bag=tmp_path / scenario.name, log=lambda _: None)
    assert not result.interrupted
    graph = sa.read_run(tmp_path / scenario.name)
    replica = sl.run_loop(sl.spec_from_nodes(scenario.nodes, scenario.duration))
    assert graph.truth['t'].size == round(scenario.duration * 20000.0)
    for series, fields in (('truth', ('t', 'energy', 'strain', 'force', 'charge')),
                           ('estimate', ('t', 'energy', 'strain', 'charge')),
                           ('command', ('t', 'power', 'peak_current'))):
        for field in fields:  # exact: one machine, the same code (module docstring)
            np.testing.assert_array_equal(getattr(replica, series)[field],
                                          getattr(graph, series)[field],
                                          err_msg=f'{series}.{field}')


def _spec(scenario):
    return sl.spec_from_nodes(scenario.nodes, scenario.duration,
                              flyback=FlybackConfig(turns_ratio=GRAPH_N))


def test_the_replica_gives_the_full_length_graph_numbers():
    # rel 1e-9: each libm / numpy call is within a few ulp on any CPU and the loop kept its
    # switching decisions, so they moved by 2.7e-15 at most (module docstring), 4e5 times
    # less than this; RESULTS.md prints the cut-off to 0.1 Hz (4e-4)
    fig8 = fig8_energy_steps('3pc', 'ekf')
    assert sl.fig8_energy_std(sl.run_loop(_spec(fig8))) == pytest.approx(
        GRAPH_FIG8_3PC_EKF_ENERGY_STD, rel=1e-9, abs=0.0)
    fig9 = fig9_energy_sweep('2pc4', 'sensor')
    spec = _spec(fig9)
    assert sl.fig9_cutoff(sl.run_loop(spec), spec.waveform) == pytest.approx(
        GRAPH_FIG9_2PC4_SENSOR_CUTOFF, rel=1e-9, abs=0.0)


def test_a_larger_turns_ratio_charges_slower():
    # BCM packet power (I_m,max / 2) / (1 / V_in + n / v_DE): about 1 / n at 1-2 kV
    scenario = fig8_energy_steps('2pc8', 'sensor', duration=0.01, window=(0.008, 0.01),
                                 steps=(0.0,), energies=(12.0e-3,))
    energies = {}
    for n in (2000.0, 3000.0):
        spec = sl.spec_from_nodes(scenario.nodes, scenario.duration,
                                  flyback=FlybackConfig(turns_ratio=n))
        energies[n] = sl.run_loop(spec).truth['energy'][39]  # after 2 ms of charging
    assert energies[3000.0] / energies[2000.0] == pytest.approx((2000.0 / 3000.0) ** 2,
                                                                rel=0.15)


@pytest.mark.parametrize('change, match', [
    (lambda nodes: (*nodes, NodeSpec('load_profile', {})), 'load_profile'),
    (lambda nodes: tuple(NodeSpec(n.executable, {**n.parameters, 'omega_g': 2430.0})
                         if n.executable == 'smc_controller' else n for n in nodes), 'omega_g'),
    (lambda nodes: tuple(NodeSpec(n.executable, {**n.parameters, 'block_size': 20})
                         if n.executable == 'bench' else n for n in nodes), 'block period'),
])
def test_what_the_replica_does_not_model_is_refused(change, match):
    nodes = fig8_energy_steps('3pc', 'ekf').nodes
    with pytest.raises(sl.ReplicaError, match=match):
        sl.spec_from_nodes(change(nodes), 0.01)
