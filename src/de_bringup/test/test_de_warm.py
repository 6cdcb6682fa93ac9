"""
``de_warm``: the kernels the nodes run end up in numba's cache, so a later process compiles
nothing (the start-up target holds from the first run after ``./de bootstrap``).
"""

import os
import subprocess
import sys

import pytest

from de_node_common import jit

KERNELS = ('de_hw_sim.stack_kernel.run_block', 'de_hw_sim.tube_kernel.bench_block',
           'de_self_sensing.ekf_kernel.step_block',
           'de_self_sensing.charge_state_kernel.run_block')


def warm(cache_dir):
    env = {**os.environ, 'NUMBA_CACHE_DIR': str(cache_dir)}
    return subprocess.run([sys.executable, '-m', 'de_bringup.tools.de_warm'], env=env,
                          capture_output=True, text=True, timeout=300)


def fates(stdout):
    """Kernel name -> its line's verdict ('compiled' or 'read from the cache')."""
    out = {}
    for line in stdout.splitlines():
        name, _, rest = line.partition(': ')
        if name in KERNELS:
            out[name] = 'compiled' if rest.startswith('compiled') else (
                'cache' if rest.startswith('read from the cache') else rest)
    return out


@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
def test_a_second_process_reads_every_kernel_from_the_cache(tmp_path):
    first = warm(tmp_path)
    assert first.returncode == 0, first.stderr
    assert fates(first.stdout) == dict.fromkeys(KERNELS, 'compiled'), first.stdout
    assert list(tmp_path.glob('rest_state_*.txt')), 'the EKF rest state was not kept'
    second = warm(tmp_path)
    assert second.returncode == 0, second.stderr
    assert fates(second.stdout) == dict.fromkeys(KERNELS, 'cache'), second.stdout


@pytest.mark.skipif(not jit.AVAILABLE, reason='numba is not installed')
def test_an_unusable_cache_dir_is_said_with_the_one_used_instead(tmp_path):
    not_a_dir = tmp_path / 'cache'
    not_a_dir.write_text('')
    out = warm(not_a_dir)
    assert out.returncode == 0, out.stderr
    said = [line for line in out.stderr.splitlines() if 'refused' in line]
    assert len(said) == 1, out.stderr
    assert f'NUMBA_CACHE_DIR={not_a_dir} refused (not a directory)' in said[0]
    assert 'cached in ' in said[0] and '__pycache__' in said[0]


def test_help_says_what_it_does():
    out = subprocess.run([sys.executable, '-m', 'de_bringup.tools.de_warm', '--help'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert 'numba' in out.stdout and 'NUMBA_CACHE_DIR' in out.stdout
