"""
One side of a rig split over two hosts, all its nodes in one process: run inside a netns.

``test_two_hosts.py`` starts one of these at each end of a veth pair, as
``ip netns exec NS python two_hosts.py SPEC.json``. SPEC is a JSON object:

- ``nodes``: ``[[executable, {name: value, ...}], ...]``, executables of ``de_run``
  (``de_bringup.graph.spec.NODE_REGISTRY``), built in this process with those parameters;
- ``recorder``: the recorder's parameters (``bag``, ``stamps``), or null for none;
- ``release``: release the bench (``hold_start: false``, a parameter call over the link) once
  this side's recorder is connected to every publisher, the start gate of ``de_run``;
- ``duration``: stop when ``/clock`` reaches it and the recorder has drained, s (lockstep);
  null: run until SIGINT/SIGTERM (a real-time bench never falls quiet to drain);
- ``ready``: a file created once the nodes are up (and the bench released);
- ``result``: where the result goes at the end, JSON: ``counts`` (recorder, per topic),
  ``status`` (each node's counters, as on ``/diagnostics``), ``watchdog_trips`` (bench),
  ``sim_time``.

Exit status 0, or 1 with one line on stderr when the graph did not come up.
"""

import json
from pathlib import Path
import sys

import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from de_bringup.graph.runner import drain_recorder
from de_bringup.graph.progress import Monitor
from de_bringup.graph.spec import node_class
from de_bringup.graph.runner import release_benches
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunInterrupted
from de_bringup.nodes.recorder_node import RecorderNode
from de_node_common.node_main import make_executor
from de_node_common.node_main import StopSignals


def _overrides(params: dict) -> list:
    return [Parameter(name, value=value) for name, value in params.items()]


def main(argv: list) -> int:
    spec = json.loads(Path(argv[1]).read_text())
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopSignals().install()
    executor = make_executor(context)
    monitor = Monitor(context=context)
    nodes = [monitor]
    built = {}
    recorder = None
    status = 0
    try:
        for executable, params in spec['nodes']:
            built[executable] = node_class(executable)(
                parameter_overrides=_overrides(params), context=context)
            nodes.append(built[executable])
        if spec.get('recorder'):
            recorder = RecorderNode(parameter_overrides=_overrides(spec['recorder']),
                                    context=context)
            nodes.append(recorder)
        for node in nodes:
            executor.add_node(node)
        if spec.get('release'):
            release_benches(executor, monitor, recorder, ['/bench'], None, print, stop,
                           timeout=30.0)
        Path(spec['ready']).touch()
        duration = spec.get('duration')
        while not stop.requested:
            if duration is not None and monitor.sim_time >= duration - 1e-9:
                # the run's end: what is still in flight to the recorder is drained first
                if recorder is not None:
                    drain_recorder(executor, recorder)
                break
            executor.spin_once(timeout_sec=0.05)
    except RunError as err:
        print(f'two_hosts: {err}', file=sys.stderr)
        status = 1
    except RunInterrupted:
        print('two_hosts: stopped before the bench was released', file=sys.stderr)
    finally:
        result = {'sim_time': monitor.sim_time, 'counts': {}, 'status': {},
                  'watchdog_trips': None}
        if recorder is not None:
            recorder.close()
            result['counts'] = recorder.counts
        for executable, node in built.items():
            if hasattr(node, 'status'):
                result['status'][executable] = dict(node.status.counts)
            if hasattr(node, 'watchdog_trips'):
                result['watchdog_trips'] = node.watchdog_trips
        for node in reversed(nodes):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        stop.restore()
        rclpy.try_shutdown(context=context)
        Path(spec['result']).write_text(json.dumps(result))
    return status


if __name__ == '__main__':
    sys.exit(main(sys.argv))
