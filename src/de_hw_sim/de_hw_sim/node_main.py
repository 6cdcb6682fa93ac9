"""
The ``main()`` of a node executable: init, build, spin, shut down, exit code.

A node whose parameters are refused at construction logs why and exits with status 2,
without a traceback; SIGINT and SIGTERM end the spin and exit 0 (ros2/demos talker
behaviour). The signals only set a flag that the spin loop reads: rclpy's own handlers, or a
Python ``KeyboardInterrupt``, can land inside a pybind11 call (``take_message``) and surface as
a ``RuntimeError`` instead of a clean shutdown.

Two copies of this module exist on purpose, ``de_hw_sim.node_main`` and
``de_self_sensing.node_main``: the bench package may import only ``de_interfaces`` (DESIGN.md),
so it cannot share the estimators' copy. ``test/test_node_main_copies.py`` keeps them equal.

Executor: rclpy's ``EventsExecutor`` (``rclpy.experimental``, in this Jazzy build) by default.
The ``SingleThreadedExecutor`` rebuilds its wait set over every entity of every node each time
it runs out of ready work, which was ~65 % of the wall time of a lockstep run; the events
executor dispatches from middleware callbacks instead: the tube closed loop (bench, estimator,
controller, setpoint source and recorder in one process) went from a real-time factor of 12
to 34 on the same machine in the same run. ``DE_EXECUTOR=single`` selects the classic one.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def make_executor(context=None):
    """The executor of every node process and of the runner (see the module docstring)."""
    kind = os.environ.get('DE_EXECUTOR', 'events')
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind != 'events':
        msg = f'DE_EXECUTOR must be events or single, got {kind!r}'
        raise ValueError(msg)
    from rclpy.experimental import EventsExecutor
    # It calls faulthandler.enable(), which needs a real file descriptor behind sys.stderr;
    # a replaced stderr (an embedding tool, pytest's capsys) has none: use the process's own.
    try:
        sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        saved, sys.stderr = sys.stderr, sys.__stderr__
        try:
            return EventsExecutor(context=context)
        finally:
            sys.stderr = saved
    return EventsExecutor(context=context)


class StopSignals:
    """SIGINT and SIGTERM set ``requested`` (and remember which) instead of raising."""

    def __init__(self) -> None:
        self.requested = 0  # the signal number, 0 while none came
        self._previous = {}

    def install(self) -> StopSignals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _on_signal(self, signum, _frame) -> None:
        self.requested = signum


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """
    Run one node until SIGINT, SIGTERM or shutdown.

    :param make_node: builds the node (after ``rclpy.init``).
    :param args: command-line arguments, ``sys.argv`` when None.
    :returns: the process exit status.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals().install()
    node = None
    executor = make_executor()
    try:
        try:
            node = make_node()
        except (ParameterException, ValueError) as err:
            print(f'{sys.argv[0]}: refused to start: {err}', file=sys.stderr)
            return 2
        executor.add_node(node)
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        stop.restore()
        rclpy.try_shutdown()
    return 0
