"""
numba as an optional accelerator of the per-sample kernels (no rclpy here).

``njit`` and ``register_jitable`` are numba's where it is installed; elsewhere they are
stand-ins that leave a function plain Python (with itself as its ``py_func``), so every kernel
has one source that runs compiled or as its pure-Python original. ``AVAILABLE`` says which,
``IMPORT_ERROR`` why not.

numba's import also imports ``coverage`` when it is installed (``numba.misc.coverage_support``,
to report compiled lines to a running measurement; about 50 ms of numba's 0.3 s, paid by
every node process at start). No measurement can be running when ``coverage`` is not imported
yet (``coverage run`` and pytest-cov import it before any of our code), so numba is then
imported with ``coverage`` held unimportable (a ``None`` entry in ``sys.modules``, which makes
its ``import`` raise ``ImportError``; numba takes that as coverage not installed) and the
entry is removed afterwards: a later ``import coverage`` works as usual. Under a running
measurement numba keeps its coverage support.
"""

import sys

_HOLD_COVERAGE = 'coverage' not in sys.modules
if _HOLD_COVERAGE:
    sys.modules['coverage'] = None
try:
    from numba import njit
    from numba.extending import register_jitable
    AVAILABLE = True
    IMPORT_ERROR = ''
except ImportError as err:  # pragma: no cover - exercised where numba is missing
    AVAILABLE = False
    IMPORT_ERROR = str(err)

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        """Stand-in decorator: the function stays plain Python (and is its own py_func)."""
        def wrap(function):
            function.py_func = function
            return function
        return wrap

    def register_jitable(function):  # type: ignore[no-redef]
        """Stand-in decorator: the helper stays plain Python."""
        return function
finally:
    if _HOLD_COVERAGE and sys.modules.get('coverage', ()) is None:
        del sys.modules['coverage']

__all__ = ['AVAILABLE', 'IMPORT_ERROR', 'njit', 'register_jitable']
