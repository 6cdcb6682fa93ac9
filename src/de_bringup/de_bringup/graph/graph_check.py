"""
The graph check before the bench is released: a subscribed topic nothing publishes refuses the run in one line.

``setpoint``, ``load`` and ``command`` may come later (``de_setpoint``, a controller started
by hand); a publisher outside the run may take ``GRAPH_WAIT`` s to be seen.
"""

from __future__ import annotations

import time

from rclpy.node import Node

from de_bringup.graph.progress import Monitor
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunInterrupted
from de_bringup.graph.spec import RunSpec


# Topics a node may subscribe to with nothing publishing them yet: setpoints and loads come
# when someone sends them (de_setpoint, a load_profile started later), and the bench waits for
# its commander itself (a controller started by hand).
MAY_COME_LATER = frozenset({'setpoint', 'load', 'command'})


GRAPH_WAIT = 2.0  # s: how long a publisher outside the run (a node started by hand) may take


def why_unpublished(spec: RunSpec, subscriber: str, topic: str) -> str:
    """Why nothing of ``spec`` publishes ``topic`` that ``subscriber`` needs, and the fix."""
    names = {n.executable for n in spec.nodes}
    base = topic.rsplit('/', 1)[-1]
    if base == 'strain' and 'fft_estimator' in names:
        return ('fft_estimator publishes no strain (no displacement) without a sensing model: '
                'give it the calibration, --params-file fft_estimator:CALIBRATION.yaml '
                "(de_calibrate writes one; a scenario's is in bags/<run>_calibration/)")
    if base == 'strain':
        return 'add an estimator that publishes it (ekf_estimator, or fft_estimator with a model)'
    if base == 'clock' and not spec.lockstep:
        if subscriber == 'setpoint_waveform':
            return ('a real-time bench publishes no /clock: set setpoint_waveform:clock=system '
                    '(its default with --realtime)')
        return f'a real-time bench publishes no /clock, by which {subscriber} is timed'
    return 'no node of the run publishes it, and none outside it does yet'


def graph_problems(spec: RunSpec, subscriptions, publishers, published_outside) -> list[str]:
    """
    What keeps the graph from running, one sentence each, from the run's ``(node, topic)``
    ``subscriptions``, ``publishers`` and ``published_outside``.
    """
    problems = []
    for node, topic in dict.fromkeys(subscriptions):
        base = topic.rsplit('/', 1)[-1]
        # a real-time bench has a /clock publisher, but publishes nothing on it
        silent_clock = base == 'clock' and not spec.lockstep
        if base in MAY_COME_LATER or (not silent_clock and (
                topic in publishers or published_outside(topic))):
            continue
        executable = node.rsplit('/', 1)[-1]
        problems.append(f'{node} subscribes {topic}, which nothing publishes: '
                        f'{why_unpublished(spec, executable, topic)}')
    return problems


def _run_endpoints(monitor: Monitor, spec: RunSpec, built: list[Node]):
    """
    ``(subscriptions, publishers)`` of the run's nodes, from the nodes (one process) or the ROS
    graph (children; None until all are discovered).
    """
    subscriptions, publishers = [], set()
    if built:
        for node in built:
            name = node.get_fully_qualified_name()
            subscriptions += [(name, sub.topic_name) for sub in node.subscriptions]
            publishers |= {pub.topic_name for pub in node.publishers}
        return subscriptions, publishers
    known = set(monitor.get_node_names_and_namespaces())
    for rig in spec.rig_namespaces():
        namespace = '/' + rig.strip('/')
        for node in spec.nodes:
            if (node.executable, namespace) not in known:
                return None
            name = namespace.rstrip('/') + '/' + node.executable
            subscriptions += [(name, topic) for topic, _ in
                              monitor.get_subscriber_names_and_types_by_node(
                                  node.executable, namespace)]
            publishers |= {topic for topic, _ in monitor.get_publisher_names_and_types_by_node(
                node.executable, namespace)}
    return subscriptions, publishers


def check_graph(executor, monitor, spec, built, children, stop, timeout: float = 20.0) -> None:
    """Refuse a graph that cannot run (:func:`graph_problems`) while the bench is held."""
    deadline = time.monotonic() + timeout
    patience = None
    while True:
        if stop.requested:
            raise RunInterrupted
        if children is not None:
            children.check()
        endpoints = _run_endpoints(monitor, spec, built)
        if endpoints is not None:
            problems = graph_problems(spec, *endpoints,
                                      lambda topic: monitor.count_publishers(topic) > 0)
            if not problems:
                return
            patience = patience or time.monotonic() + GRAPH_WAIT
            if time.monotonic() > patience:
                raise RunError('the graph cannot run: ' + '; '.join(problems))
        elif time.monotonic() > deadline:
            msg = f'the graph did not come up within {timeout:g} s (a node did not start)'
            raise RunError(msg)
        executor.spin_once(timeout_sec=0.05)

