"""de_node_common.jit: numba without its coverage import, unless a measurement runs."""

import subprocess
import sys

import pytest

from de_node_common import jit

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason=f'numba: {jit.IMPORT_ERROR}')


def fresh_interpreter(code: str) -> list[str]:
    """The lines ``code`` prints in a new Python process (nothing imported before it)."""
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    return out.stdout.split()


def test_numba_import_leaves_coverage_unimported_and_importable():
    got = fresh_interpreter(
        'import sys\n'
        'from de_node_common import jit\n'
        'import numba.misc.coverage_support as support\n'
        "print(jit.AVAILABLE, 'coverage' in sys.modules, support.coverage_available)\n"
        'import coverage\n'
        'print(coverage.Coverage is not None)\n')
    # compiled, coverage not imported by numba, numba without its coverage hook; then the
    # user's own import of coverage works as usual
    assert got == ['True', 'False', 'False', 'True']


def test_a_running_coverage_measurement_keeps_numbas_coverage_support():
    got = fresh_interpreter(
        'import coverage\n'
        'from de_node_common import jit\n'
        'import numba.misc.coverage_support as support\n'
        'print(jit.AVAILABLE, support.coverage_available)\n')
    assert got == ['True', 'True']


def test_a_kernel_compiled_after_the_import_runs_and_keeps_its_python_original():
    @jit.njit(cache=False)
    def twice(x):
        return 2.0 * x

    assert twice(1.5) == 3.0
    assert twice.py_func(1.5) == 3.0
