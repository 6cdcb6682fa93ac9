"""
``de_warm``: compile the per-sample kernels into numba's on-disk cache, before the first run.

Each kernel (stack and tube benches, EKF) is warmed ROS-free through the class its node drives it
with, for the node's argument types; the EKF's rest state at 0 V is kept beside them. One line per
kernel. Exit 1 when numba can cache nowhere; without numba, 0.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import os
import sys
import tempfile
import time

from de_bringup.tools.cli import fail

PROG = 'de_warm'


def _stack_bench() -> None:
    from de_hw_sim.bench_model import Command
    from de_hw_sim.stack_bench import StackFlybackBench

    StackFlybackBench(compiled=True).simulate_block(Command(voltage=100.0), 20, 0.0)


def _tube_bench() -> None:
    from de_hw_sim.bench_model import Command
    from de_hw_sim.tube_bench import TubeHvaBench

    TubeHvaBench(compiled=True).simulate_block(Command(voltage=100.0), 32, 0.0)


def _ekf() -> None:
    import numpy as np

    from de_self_sensing.ekf_filters import make_ekf

    make_ekf(implementation='compiled').step_block(np.full(20, 100.0), np.zeros(20))


def _charge_state_ekf() -> None:
    import numpy as np

    from de_self_sensing.charge_state_ekf import ChargeStateEkf

    ChargeStateEkf(implementation='kernel').step_block(np.full(20, 100.0), np.zeros(20))


def _rest_state() -> None:
    from de_models import stack as mat

    mat.rest_state(0.0, mat.StackParameters())


def _dispatchers() -> dict[str, object]:
    """Every compiled kernel by name: the numba dispatchers whose cache the warm-ups fill."""
    from de_hw_sim import stack_kernel
    from de_hw_sim import tube_kernel
    from de_self_sensing import charge_state_kernel
    from de_self_sensing import ekf_kernel

    return {'de_hw_sim.stack_kernel.run_block': stack_kernel.run_block,
            'de_hw_sim.tube_kernel.bench_block': tube_kernel.bench_block,
            'de_self_sensing.ekf_kernel.step_block': ekf_kernel.step_block,
            'de_self_sensing.charge_state_kernel.run_block': charge_state_kernel.run_block}


# (what, warm-up, the kernels it compiles); run in this order
WARM_UPS: tuple[tuple[str, Callable[[], None], tuple[str, ...]], ...] = (
    ('stack bench (StackFlybackBench)', _stack_bench, ('de_hw_sim.stack_kernel.run_block',)),
    ('tube bench (TubeHvaBench)', _tube_bench, ('de_hw_sim.tube_kernel.bench_block',)),
    ('EKF (make_ekf compiled)', _ekf, ('de_self_sensing.ekf_kernel.step_block',)),
    ('charge-state EKF (ChargeStateEkf kernel)', _charge_state_ekf,
     ('de_self_sensing.charge_state_kernel.run_block',)),
)


class NoNumba(RuntimeError):
    """numba is not installed: nothing to compile."""


def refused_cache_dir() -> str:
    """Why numba refuses ``NUMBA_CACHE_DIR`` ('' when unset or usable, by numba's own test)."""
    path = os.environ.get('NUMBA_CACHE_DIR', '')
    if not path:
        return ''
    if os.path.exists(path) and not os.path.isdir(path):
        return f'NUMBA_CACHE_DIR={path} refused (not a directory)'
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as err:
        return f'NUMBA_CACHE_DIR={path} refused ({err.strerror or err})'
    return ''


def cache_dirs(kernels: dict[str, object]) -> list[str]:
    """The directories numba keeps the kernels' cache in, sorted."""
    return sorted({kernel._cache._cache_path for kernel in kernels.values()})


def warm(log: Callable[[str], None]) -> dict[str, str]:
    """Run every warm-up; each kernel's fate, ``compiled`` or ``cache`` (NoNumba, RuntimeError)."""
    from de_node_common import jit

    if not jit.AVAILABLE:
        raise NoNumba(f'numba is not installed ({jit.IMPORT_ERROR})')
    refused = refused_cache_dir()
    kernels = _dispatchers()
    if refused:  # on stderr, --quiet or not
        print(f'{PROG}: {refused}; the kernels are cached in {", ".join(cache_dirs(kernels))}'
              ', the EKF rest state nowhere (each start solves it)', file=sys.stderr)
    fate = {}
    for what, run, names in WARM_UPS:
        t0 = time.perf_counter()
        run()
        took = time.perf_counter() - t0
        for name in names:
            stats = kernels[name].stats
            fate[name] = 'compiled' if sum(stats.cache_misses.values()) else 'cache'
            verb = 'compiled' if fate[name] == 'compiled' else 'read from the cache'
            log(f'{name}: {verb} ({what}, {took:.2f} s)')
    t0 = time.perf_counter()
    _rest_state()
    log(f'EKF rest state at 0 V: ready ({time.perf_counter() - t0:.2f} s)')
    return fate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split('\n\n')[0].split(': ', 1)[1],
        epilog='./de bootstrap runs it when a kernel source changed; NUMBA_CACHE_DIR, if '
               'set, is where the cache goes (as for the nodes).')
    parser.add_argument('--quiet', action='store_true', help='print nothing but errors')
    args = parser.parse_args(argv)
    log = (lambda line: None) if args.quiet else (lambda line: print(line, flush=True))
    try:
        warm(log)
    except NoNumba as err:
        log(f'{PROG}: nothing to compile: {err}')
    except Exception as err:  # noqa: BLE001 - one line, the exit status says it failed
        return fail(PROG, f'{type(err).__name__}: {err}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
