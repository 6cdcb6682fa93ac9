"""de_node_common.jit: numba without its coverage and scipy.linalg imports at start."""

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
