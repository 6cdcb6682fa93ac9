"""
numba as an optional accelerator of the per-sample kernels (no rclpy here).

``njit`` and ``register_jitable`` are numba's where it is installed; elsewhere stand-ins that
leave a function plain Python (its own ``py_func``), so every kernel has one source, compiled
or not. ``AVAILABLE`` says which, ``IMPORT_ERROR`` why not.

While numba is imported, ``coverage`` and ``scipy.linalg`` (not yet imported) are held
unimportable (a ``None`` in ``sys.modules``) to save start-up time, then released. Invariant:
no kernel uses ``np.correlate``, ``np.convolve``, ``np.dot``, ``@`` or ``np.linalg``, whose
numba versions want the BLAS check. Details: docs/RUNNING.md, "Node processes".
"""

import sys

# package -> why numba imports it (the module docstring)
HELD = {'coverage': 'report compiled lines to a coverage measurement',
        'scipy.linalg': "the BLAS check of numba's inner product"}

_held = [name for name in HELD if name not in sys.modules]
for _name in _held:
    sys.modules[_name] = None
try:
    from numba import njit as _numba_njit
    from numba.extending import register_jitable
    import numba.np.arraymath  # noqa: F401 (its BLAS check runs now, while scipy.linalg is held)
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
    for _name in _held:
        if sys.modules.get(_name, ()) is None:
            del sys.modules[_name]


# What was wrong with the cache entries that could not be read, one line each (CACHE_PROBLEMS).
CACHE_PROBLEMS: list[str] = []


if AVAILABLE:
    def njit(*args, **kwargs):
        """
        numba's ``njit``; with ``cache=True`` an unreadable cache entry is compiled anew and saved
        over, and said in one line on stderr and in :data:`CACHE_PROBLEMS`.
        """
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return _numba_njit(args[0])

        def wrap(function):
            dispatcher = _numba_njit(*args, **kwargs)(function)
            if kwargs.get('cache'):
                _guard_cache_reads(dispatcher)
            return dispatcher
        return wrap


def _guard_cache_reads(dispatcher) -> None:
    """Make an unreadable cache entry of ``dispatcher`` a miss (numba compiles, then saves)."""
    cache = dispatcher._cache
    load = cache.load_overload
    name = f'{dispatcher.py_func.__module__}.{dispatcher.py_func.__qualname__}'

    def load_overload(sig, target_context):
        try:
            return load(sig, target_context)
        except Exception as err:  # noqa: BLE001 - whatever the unpickler met in the file
            problem = (f'{name}: its cache entry in {cache.cache_path} could not be read '
                       f'({type(err).__name__}: {err}): compiled anew, saved over it')
            CACHE_PROBLEMS.append(problem)
            print(f'[jit] {problem}', file=sys.stderr, flush=True)
            return None

    cache.load_overload = load_overload


def typed_entry(dispatcher, *example_args):
    """
    The machine code of ``dispatcher`` for the types of ``example_args``, called without numba's
    per-call type dispatch (without numba: ``dispatcher`` itself).

    The caller must pass exactly the example's types at every call: arguments are converted by
    the compiled signature and no array's dtype or layout is checked.
    """
    if not AVAILABLE:
        return dispatcher
    from numba import typeof

    return dispatcher.compile(tuple(typeof(a) for a in example_args))


__all__ = ['AVAILABLE', 'CACHE_PROBLEMS', 'IMPORT_ERROR', 'njit', 'register_jitable',
           'typed_entry']
