"""
Short soak: the tube closed loop for 300 s of sim time with recording does not grow memory.

The hour-long form is ``de_benchmark --only soak`` (README); this one samples the resident
memory of the process once a second of wall time and compares the end with the level at 20 %
of the run (after start-up allocations settle). Memory only: speed is the benchmark's. The
sensing model is the session's one tube_calibration run (test/conftest.py).
"""

import pytest

from benchmarks.soak import soak
from benchmarks.soak import soak_summary
from de_bringup.graph.parameters import load_params_file
from de_bringup.graph.spec import NodeSpec
from de_bringup.scenarios.tube import closed_loop_nodes

pytestmark = pytest.mark.ros


def test_tube_loop_soak_without_memory_growth(tmp_path, tube_calibration_file):
    cal = load_params_file(tube_calibration_file, 'fft_estimator')
    nodes = tuple(NodeSpec(n.executable, {**n.parameters, **cal})
                  if n.executable == 'fft_estimator' else n
                  for n in closed_loop_nodes({'shape': 'multisine'}, 'estimate'))
    result, samples = soak(nodes, 300.0, tmp_path / 'soak', every=0.5)
    assert result.sim_time >= 300.0 - 1e-6 and not result.interrupted
    rss_start, rss_end, _, _ = soak_summary(samples)
    # 300 s of sim is 9600 blocks: a leak of even 2 kB per block would add ~19 MiB.
    assert rss_end - rss_start < 10.0, samples
    # every block of every topic recorded throughout (load has no publisher in this run)
    # /load has no publisher here; /diagnostics comes once a wall second, not once a block
    assert all(n >= 9600 for topic, n in result.counts.items()
               if topic not in ('/load', '/diagnostics'))
