"""Rigs of the node tests: a node under test and a probe node on the test's graph."""

import functools
import time

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter


def rig_factory(rig_class):
    """A fixture ``rig``: ``rig(*args, **kwargs)`` is ``rig_class(ros_graph, namespace, ...)``."""

    @pytest.fixture
    def rig(ros_graph, namespace):
        return functools.partial(rig_class, ros_graph, namespace)

    return rig


class ProbeRig:
    """``node_class`` with ``overrides`` (Parameters) and ``params``, and its ``probe`` node."""

    def __init__(self, graph, namespace, node_class, overrides=(), **params):
        overrides = [*overrides, *(Parameter(k, value=v) for k, v in params.items())]
        self.node = graph.add(node_class(context=graph.context, namespace=namespace,
                                         parameter_overrides=overrides))
        self.probe = graph.add(Node('probe', context=graph.context, namespace=namespace))
        self.executor = graph.executor

    def collect(self, msg_type, topic, qos):
        """The list the probe appends each message of ``topic`` to."""
        received = []
        self.probe.create_subscription(msg_type, topic, received.append, qos)
        return received


def spin_while_running(proc, executor, timeout=60.0):
    """Spin ``executor`` while ``proc`` runs, SIGKILL it after ``timeout`` s: (stdout, stderr)."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    if proc.poll() is None:
        proc.kill()
    return proc.communicate(timeout=10)


def assert_refused(node_class, ros_context, namespace, overrides, match):
    """``node_class`` with the parameter ``overrides`` refuses to start, saying ``match``."""
    from de_node_common.params import NodeParameterError

    with pytest.raises(NodeParameterError, match=match):
        node_class(context=ros_context, namespace=namespace, parameter_overrides=overrides)
