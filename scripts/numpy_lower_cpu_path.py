"""
Print the ``NPY_DISABLE_CPU_FEATURES`` value that moves numpy one CPU path down on this machine.

numpy picks its SIMD kernels for ``exp``, ``log``, ``arctanh``, ``tanh``, ... at start from the
CPU's features; the kernels of different feature groups differ from each other and from the C
library in the last bit. ``./de test --lower-cpu-path`` runs the numerics tests with the
highest group this machine has left out, so one machine checks two paths: on an AVX-512 CPU
(found X86_V4) it leaves out X86_V4 and the AVX-512 groups above it, which is the path of an
AVX2 machine; on an AVX2 CPU it leaves out X86_V3, the baseline path. Prints nothing where
numpy dispatches to no group beyond its baseline (then there is no lower path to run).

Usage: ``python scripts/numpy_lower_cpu_path.py [--explain]``
"""

import sys


def lower_path_features() -> list[str]:
    """The dispatched feature groups to disable: the highest x86 level found and all above."""
    from numpy._core._multiarray_umath import __cpu_dispatch__
    from numpy._core._multiarray_umath import __cpu_features__

    found = [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]
    for level in ('X86_V4', 'X86_V3'):
        if level in found:
            return found[found.index(level):]
    return found[-1:]  # another architecture: its highest group


def main(argv: list[str]) -> int:
    if argv not in ([], ['--explain']):
        print(__doc__.strip(), file=sys.stderr)
        return 2
    features = lower_path_features()
    if argv:
        import numpy as np

        print(f'numpy {np.__version__}: leaving out {" ".join(features) or "nothing"}',
              file=sys.stderr)
    print(' '.join(features))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
