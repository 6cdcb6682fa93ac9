"""Raising a process's scheduling: applied where permitted, said in one line either way."""

import os
import subprocess
import sys

import pytest

from de_node_common.scheduling import raise_priority


def run_in_child(policy: str) -> tuple[str, int, int]:
    # in a child process: the test process keeps its own scheduling
    code = ('import os; from de_node_common.scheduling import raise_priority; '
            f'print(raise_priority({policy!r})); '
            'print(os.sched_getscheduler(0)); print(os.getpriority(os.PRIO_PROCESS, 0))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60).stdout.splitlines()
    return out[0], int(out[1]), int(out[2])


def test_fifo_applies_where_permitted_and_says_what_applies():
    line, policy, _ = run_in_child('fifo')
    if 'SCHED_FIFO priority' in line:
        assert policy == os.SCHED_FIFO
    else:  # not root, no RLIMIT_RTPRIO: the fall-back is said
        assert 'not permitted' in line and policy == os.SCHED_OTHER


def test_none_leaves_the_process_as_started():
    line, policy, nice = run_in_child('none')
    assert 'as started' in line and policy == os.sched_getscheduler(0)
    assert nice == os.getpriority(os.PRIO_PROCESS, 0)


def test_an_unknown_policy_is_refused():
    with pytest.raises(ValueError, match='fifo, nice, none'):
        raise_priority('fastest')
