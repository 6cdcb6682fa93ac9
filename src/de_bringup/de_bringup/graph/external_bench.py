"""
A run against a bench already running in the namespace (ours started by hand, another host, a
driver): its topics waited for, its ``lockstep``, ``hold_start`` and ``commander`` judged.

The bench is the node that publishes ``voltage``; a bench in the other time mode, or naming
another commander, is refused in one line; a held one is released once the recorder is
connected; the duration counts from where it is (docs/RUNNING.md, "An external bench").
"""

from __future__ import annotations

import dataclasses
import time

from rcl_interfaces.msg import ParameterType
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient

from de_node_common.topics import CLOCK

# Wall s to wait for the bench's parameter services once its topics are there (discovery of
# services comes with that of the node's topics, but may lag them by a heartbeat).
PARAMETER_WAIT = 3.0
# Parameters of ours the runner reads from an external bench that has them.
READ = ('lockstep', 'hold_start', 'commander')


class ExternalBenchError(Exception):
    """The external bench is missing or unusable; the message is one line."""


@dataclasses.dataclass(frozen=True)
class ExternalBench:
    """
    The bench found: ``node`` (full name of the ``voltage`` publisher) and ``parameters`` (its
    ``lockstep``, ``hold_start``, ``commander``; empty when it answers none).
    """

    node: str
    parameters: dict

    @property
    def held(self) -> bool:
        """The bench waits for ``hold_start`` to be set false (ours, started with it true)."""
        return self.parameters.get('hold_start') is True


def bench_topics(namespace: str, lockstep: bool) -> tuple[str, ...]:
    """The fully qualified topics a bench in ``namespace`` publishes."""
    base = '/' + namespace.strip('/') if namespace.strip('/') else ''
    topics = tuple(f'{base}/{name}' for name in ('voltage', 'current', 'truth'))
    return (*topics, CLOCK) if lockstep else topics


def missing_line(namespace: str, missing: list[str], timeout: float, lockstep: bool) -> str:
    """One line: no bench (or part of one) in ``namespace`` within ``timeout``."""
    where = '/' + namespace.strip('/') if namespace.strip('/') else 'the root namespace'
    text = (f'no external bench in {where} within {timeout:g} s: nothing publishes '
            f'{", ".join(missing)}')
    if missing == [CLOCK] and lockstep:
        text += (' (a real-time bench publishes no /clock: give --realtime for a bench '
                 'paced by the wall clock)')
    elif len(missing) >= 3:
        text += (' (start the bench first, in this namespace and ROS_DOMAIN_ID, or give '
                 '--bench-timeout)')
    return text


def wait_for_topics(spin, node, topics, timeout: float) -> list[str]:
    """Spin until each of ``topics`` has a publisher or ``timeout``; returns those without."""
    deadline = time.monotonic() + timeout
    while True:
        missing = [t for t in topics if node.count_publishers(t) == 0]
        if not missing or time.monotonic() > deadline:
            return missing
        spin()


def publisher_nodes(spin, node, topic: str, timeout: float = PARAMETER_WAIT) -> list[str]:
    """Full names of ``topic``'s publishers, waiting up to ``timeout`` for unknown names."""
    deadline = time.monotonic() + timeout
    while True:
        infos = node.get_publishers_info_by_topic(topic)
        known = [info for info in infos if not info.node_name.startswith('_NODE_')]
        if len(known) == len(infos) or time.monotonic() > deadline:
            return sorted({f'{info.node_namespace.rstrip("/")}/{info.node_name}'
                           for info in known})
        spin()


def read_parameters(spin, node, bench: str, timeout: float = PARAMETER_WAIT) -> dict:
    """``READ`` parameters of node ``bench`` that it declares; empty if it does not answer."""
    client = AsyncParameterClient(node, bench)
    deadline = time.monotonic() + timeout
    while not client.services_are_ready():
        if time.monotonic() > deadline:
            return {}
        spin()
    future = client.get_parameters(list(READ))
    while not future.done():
        if time.monotonic() > deadline + timeout:
            return {}
        spin()
    result = future.result()
    if result is None:
        return {}
    return {name: parameter_value_to_python(value) for name, value in zip(READ, result.values)
            if value.type != ParameterType.PARAMETER_NOT_SET}


def qualified(name: str, namespace: str) -> str:
    """A node name as the bench resolves its ``commander`` (relative: in its namespace)."""
    if name.startswith('/'):
        return name
    space = namespace.rstrip('/')
    return f'{space}/{name}'


def judge_bench(bench: ExternalBench, *, lockstep: bool, controller: str | None) -> list[str]:
    """
    Warnings about an external bench, one line each; ExternalBenchError for a bench in the other
    time mode or commanded by a node other than ``controller``.
    """
    p = bench.parameters
    if 'lockstep' in p and p['lockstep'] is not lockstep:
        if lockstep:
            msg = (f'the external bench {bench.node} runs in real time (lockstep false): '
                   'give --realtime')
        else:
            msg = (f'the external bench {bench.node} runs in lockstep: drop --realtime (or '
                   'start it with lockstep:=false)')
        raise ExternalBenchError(msg)
    if controller is None:
        return []
    short = controller.rsplit('/', 1)[-1]
    commander = p.get('commander')
    if commander:
        space = bench.node.rsplit('/', 1)[0]
        if qualified(commander, space) != controller:
            msg = (f'the external bench {bench.node} takes commands from '
                   f'{qualified(commander, space)} only (its commander) and would ignore '
                   f'{controller}: start it with commander:={short}')
            raise ExternalBenchError(msg)
        return []
    if commander == '' and bench.held:
        return []  # held and fresh: the composed controller is the first node it hears
    return [f'the external bench {bench.node} takes commands from '
            + ('the first node it heard (commander empty)' if commander == ''
               else 'a node the runner cannot see (it has no commander parameter)')
            + f', which must be {controller}: start an external bench with '
            f'commander:={short} (or fresh, before any other command publisher)']


def find_bench(spin, node, namespace: str, *, lockstep: bool, timeout: float) -> ExternalBench:
    """
    Wait for the bench of ``namespace`` (``spin`` spins once, ``node`` looks) and read what it says
    of itself; :raises ExternalBenchError: missing topics after ``timeout``, or two benches.
    """
    topics = bench_topics(namespace, lockstep)
    missing = wait_for_topics(spin, node, topics, timeout)
    if missing:
        raise ExternalBenchError(missing_line(namespace, missing, timeout, lockstep))
    benches = publisher_nodes(spin, node, topics[0])
    if len(benches) > 1:
        msg = (f'{len(benches)} nodes publish {topics[0]} ({", ".join(benches)}): one bench '
               'per namespace')
        raise ExternalBenchError(msg)
    bench = benches[0] if benches else topics[0].rsplit('/', 1)[0] + '/bench'
    return ExternalBench(node=bench, parameters=read_parameters(spin, node, bench))
