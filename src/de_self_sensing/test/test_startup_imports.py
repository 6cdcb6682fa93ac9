"""
Start-up cost: what a node process imports before its first block (start-up <= 2 s).

filterpy (through scipy.stats, about 0.4 s) is only the reference EKF's; scipy.signal only the
Python filters'; scipy.optimize only the rest-state solve's, once per input (then the state is
read back from its memo). A fresh interpreter per case, so what another test imported does not
hide an import.
"""

import os
import subprocess
import sys

import pytest


def _modules_after(code: str) -> set[str]:
    """The module names a fresh interpreter holds after running ``code``."""
    probe = f'{code}\nimport sys\nprint("\\n".join(sys.modules))'
    out = subprocess.run([sys.executable, '-c', probe], check=True, capture_output=True,
                         text=True, timeout=120)
    return set(out.stdout.split())


def test_estimator_node_import_leaves_out_filterpy_and_scipy_signal():
    loaded = _modules_after('import de_self_sensing.ekf_estimator_node')
    assert not {'filterpy', 'scipy.stats', 'scipy.signal'} & loaded


def _modules_after_a_block(implementation: str, samples: int) -> set[str]:
    """The modules loaded once a ``make_ekf(implementation)`` filter ran one block."""
    return _modules_after(
        'import numpy as np\n'
        'from de_self_sensing.ekf_filters import make_ekf\n'
        f'make_ekf(implementation={implementation!r})'
        f'.step_block(np.full({samples}, 100.0), np.zeros({samples}))')


def test_compiled_filter_runs_a_block_without_filterpy():
    loaded = _modules_after_a_block('auto', 20)
    assert not {'filterpy', 'scipy.stats', 'scipy.signal'} & loaded


def test_the_reference_filter_still_loads_filterpy():
    assert 'filterpy' in _modules_after_a_block('filterpy', 3)


@pytest.mark.parametrize('module', ['de_controllers.smc_controller_node',
                                    'de_controllers.feedforward'])
def test_controller_imports_no_scipy(module):
    assert not {m for m in _modules_after(f'import {module}') if m.startswith('scipy')}


def test_a_solved_rest_state_is_read_back_without_scipy_optimize(tmp_path):
    # the first process solves (scipy.optimize); the next one reads the same floats back
    probe = ('import sys\n'
             'from de_models import stack as mat\n'
             'state = mat.rest_state(1.5e3, mat.StackParameters())\n'
             "print(*(x.hex() for x in state), 'scipy.optimize' in sys.modules)")
    env = {**os.environ, 'NUMBA_CACHE_DIR': str(tmp_path)}
    first, again = (subprocess.run([sys.executable, '-c', probe], check=True, env=env,
                                   capture_output=True, text=True, timeout=120).stdout.split()
                    for _ in range(2))
    assert first[2] == 'True' and again[2] == 'False'
    assert again[:2] == first[:2]
