"""de_node_common.jit: numba without its coverage and scipy.linalg imports at start."""

import os
import subprocess
import sys

import pytest

from de_node_common import jit

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason=f'numba: {jit.IMPORT_ERROR}')


def fresh_interpreter(code: str) -> list[str]:
    """The words ``code`` prints in a new Python process (nothing imported before it)."""
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=300)
    return out.stdout.split()


def test_a_kernel_runs_without_coverage_or_scipy_linalg_imported_and_both_import_later():
    got = fresh_interpreter(
        'import sys\n'
        'from de_node_common import jit\n'
        '@jit.njit(cache=False)\n'
        'def twice(x):\n'
        '    return 2.0 * x\n'
        'print(twice(1.5), *(name in sys.modules for name in jit.HELD))\n'
        'import coverage\n'
        'import scipy.linalg\n'
        'print(coverage.Coverage is not None, scipy.linalg.norm([3.0, 4.0]))\n')
    assert got == ['3.0', 'False', 'False', 'True', '5.0']


def test_numbas_linear_algebra_still_compiles_after_the_start():
    got = fresh_interpreter(
        'import numpy as np\n'
        'from de_node_common import jit\n'
        '@jit.njit(cache=False)\n'
        'def dot(a, b):\n'
        '    return np.dot(a, b)\n'
        'print(dot(np.array([1.0, 2.0]), np.array([3.0, 4.0])))\n')
    assert got == ['11.0']


def test_a_running_coverage_measurement_keeps_numbas_coverage_support():
    got = fresh_interpreter(
        'import coverage\n'
        'from de_node_common import jit\n'
        'import numba.misc.coverage_support as support\n'
        'print(jit.AVAILABLE, support.coverage_available)\n')
    assert got == ['True', 'True']


def test_an_unreadable_cache_entry_is_compiled_anew_and_said(tmp_path):
    # was: a truncated .nbc (a full disk, a killed writer) stopped the bench and the EKF
    # at their first call with the unpickler's EOFError
    (tmp_path / 'kernel.py').write_text(
        'from de_node_common import jit\n'
        '@jit.njit(cache=True)\n'
        'def plus_one(x):\n'
        '    return x + 1.0\n')
    code = ('import kernel\nfrom de_node_common import jit\n'
            'print(kernel.plus_one(1.5), len(jit.CACHE_PROBLEMS))\n')
    env = {**os.environ, 'NUMBA_CACHE_DIR': str(tmp_path / 'cache'),
           'PYTHONPATH': f'{tmp_path}:{os.environ.get("PYTHONPATH", "")}'}

    def run():
        return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                              timeout=300, env=env, cwd=tmp_path)

    first = run()
    assert first.returncode == 0 and first.stdout.split() == ['2.5', '0'], first.stderr
    entries = list((tmp_path / 'cache').rglob('*.nbc'))
    assert entries
    for entry in entries:
        entry.write_bytes(b'')
    damaged = run()
    assert damaged.returncode == 0, damaged.stderr
    assert damaged.stdout.split() == ['2.5', '1']
    assert 'plus_one: its cache entry' in damaged.stderr
    assert 'EOFError' in damaged.stderr and 'compiled anew' in damaged.stderr
    assert 'Traceback' not in damaged.stderr
    again = run()  # saved over: read from the cache, nothing to say
    assert again.stdout.split() == ['2.5', '0'] and '[jit]' not in again.stderr
