"""
numba as an optional accelerator of the per-sample kernels (no rclpy here).

``njit`` and ``register_jitable`` are numba's where it is installed; elsewhere they are
stand-ins that leave a function plain Python (with itself as its ``py_func``), so every kernel
has one source that runs compiled or as its pure-Python original. ``AVAILABLE`` says which,
``IMPORT_ERROR`` why not.
"""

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

__all__ = ['AVAILABLE', 'IMPORT_ERROR', 'njit', 'register_jitable']
