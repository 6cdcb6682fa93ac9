"""
Real-time scheduling of a rig's process: what the OS offers so that other programs do not delay it.

On a 2-core host, a Python process starting (imports: 100 ms of a core) delays an unprotected
real-time loop by tens of milliseconds, and the bench's watchdog then commands 0 V. Linux offers
two remedies: the ``SCHED_FIFO`` policy (the loop's threads run before every normal thread;
needs root or an ``RLIMIT_RTPRIO``), and a lower niceness (a larger share of the CPU against
normal threads; a negative niceness needs root or ``RLIMIT_NICE``). :func:`raise_priority`
applies the strongest one permitted to every thread of the process, and threads started later
inherit it (the middleware's, a runner's children). The kernel keeps 5 % of each second for
normal threads (``/proc/sys/kernel/sched_rt_runtime_us``), so a ``SCHED_FIFO`` loop that falls
behind cannot lock the host up.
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
