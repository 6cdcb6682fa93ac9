"""
Real-time scheduling of a rig's process, so that other programs do not delay it.

:func:`raise_priority` applies the strongest policy permitted (``SCHED_FIFO``: root or
``RLIMIT_RTPRIO``; else a negative niceness: root or ``RLIMIT_NICE``) to every thread of the
process; threads started later inherit it. The kernel keeps 5 % of each second for normal threads,
so a ``SCHED_FIFO`` loop cannot lock the host up. Why: docs/RUNNING.md, "Node processes".
"""

from __future__ import annotations

import os

POLICIES = ('fifo', 'nice', 'none')
FIFO_PRIORITY = 10  # of 1..99: above normal threads, below the kernel's own real-time threads
NICENESS = -10


def _threads() -> list[int]:
    try:
        return [int(tid) for tid in os.listdir('/proc/self/task')]
    except OSError:
        return [0]


def raise_priority(policy: str = 'fifo') -> str:
    """
    Raise this process's scheduling as ``policy`` asks, or as far as permitted below it.

    :param policy: ``fifo`` (``SCHED_FIFO`` at :data:`FIFO_PRIORITY`, else ``nice``), ``nice``
        (niceness :data:`NICENESS`) or ``none``.
    :returns: one line saying what applies (for the log).
    :raises ValueError: an unknown policy.
    """
    if policy not in POLICIES:
        msg = f'scheduling must be one of {", ".join(POLICIES)}, got {policy!r}'
        raise ValueError(msg)
    if policy == 'none':
        return 'scheduling: as started (none asked)'
    refused = ''
    if policy == 'fifo' and hasattr(os, 'sched_setscheduler'):
        try:
            for tid in _threads():
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        except PermissionError:
            refused = 'SCHED_FIFO not permitted (needs root or an RLIMIT_RTPRIO); '
        except OSError as err:
            refused = f'SCHED_FIFO refused ({err}); '
        else:
            return f'scheduling: SCHED_FIFO priority {FIFO_PRIORITY} for all threads'
    try:
        for tid in _threads():
            os.setpriority(os.PRIO_PROCESS, tid, NICENESS)
    except PermissionError:
        return (f'scheduling: {refused}niceness {NICENESS} not permitted either: as started; '
                'other programs on this host can delay the real-time loop')
    except OSError as err:
        return f'scheduling: {refused}niceness refused ({err}): as started'
    return f'scheduling: {refused}niceness {NICENESS} for all threads'
