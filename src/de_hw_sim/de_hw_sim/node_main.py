"""
The ``main()`` of a node executable: init, build, spin, shut down, exit code.

A node whose parameters are refused at construction logs why and exits with status 2,
without a traceback; Ctrl-C and SIGTERM exit 0 (ros2/demos talker behaviour).
"""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """
    Run one node until shutdown.

    :param make_node: builds the node (after ``rclpy.init``).
    :param args: command-line arguments, ``sys.argv`` when None.
    :returns: the process exit status.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
        except (ParameterException, ValueError) as err:
            print(f'{sys.argv[0]}: refused to start: {err}', file=sys.stderr)
            return 2
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
