"""
Who commands the bench: one node only, a rogue on the domain changes nothing, two
controllers of one name get one answer per block, ``de_run`` refuses a node given twice.

Real middleware, both executors: the bench attributes each command to its publisher by the
GID the middleware delivers with it, which takes a second reader beside rclpy's subscription.
One rogue runs in a process of its own (the installed ``constant_command``, renamed).
"""

import os
import subprocess

from de_interfaces.msg import ActuatorCommand
from de_interfaces.msg import SampleBlock
import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter

from de_bringup.graph.spec import NodeSpec
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec
from de_controllers.constant_command_node import ConstantCommandNode
from de_hw_sim.bench_node import BenchNode
from de_node_common.qos import DATA_QOS
from support import processes
from support.processes import de_run
from support.processes import executable

pytestmark = pytest.mark.ros


def make_executor(kind, context):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


class Graph:
    """Nodes on one executor of the given kind, destroyed in reverse order."""

    def __init__(self, context, kind):
        self.context = context
        self.executor = make_executor(kind, context)
        self.nodes = []
        self.silenced = []

    def add(self, node):
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def silence(self, node):
        """Take ``node`` off the executor: it hears and answers nothing more, as if dead.

        It is destroyed only in :meth:`close`: an executor may still hold a callback of it
        that was ready before the removal (both executors do), and running that callback on a
        destroyed node raises InvalidHandle.
        """
        self.executor.remove_node(node)
        self.silenced.append(node)

    def close(self):
        for node in reversed(self.nodes):
            if node not in self.silenced:
                self.executor.remove_node(node)
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()


@pytest.fixture(params=['events', 'single'])
def graph(request, ros_context):
    g = Graph(ros_context, request.param)
    try:
        yield g
    finally:
        g.close()


def bench(graph, namespace, **params):
    return graph.add(BenchNode(context=graph.context, namespace=namespace, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))


def controller(graph, namespace, voltage, name=None):
    cli = ['--ros-args', '-r', f'__node:={name}'] if name else None
    return graph.add(ConstantCommandNode(context=graph.context, namespace=namespace, cli_args=cli,
                                         parameter_overrides=[Parameter('voltage',
                                                                        value=voltage)]))


class Listener:
    """The bench's voltage blocks, as sets of the values in each block."""

    def __init__(self, graph, namespace):
        self.node = graph.add(Node('listener', context=graph.context, namespace=namespace))
        self.blocks = []
        self.node.create_subscription(SampleBlock, 'voltage', self.blocks.append, DATA_QOS)

    def voltages(self, start=0):
        return [set(b.data) for b in self.blocks[start:]]


def test_a_rogue_on_the_domain_changes_nothing_and_is_counted(
        graph, namespace, spin_until):
    # real time, the newest command applies: without the rule the rogues' 0 V / 2 kV win
    rogue_process = processes.start('de_controllers', 'constant_command', namespace,
                                    subprocess.DEVNULL, 'voltage:=2000.0',
                                    remaps=['__node:=rogue_process'])
    try:
        rig = bench(graph, namespace, lockstep=False, block_size=32, commander='ctl',
                    command_timeout=0.3)  # a loaded machine's hiccup is not a dead controller
        ctl = controller(graph, namespace, 1000.0, name='ctl')
        listener = Listener(graph, namespace)
        rogue = graph.add(Node('rogue', context=graph.context, namespace=namespace))
        pub = rogue.create_publisher(ActuatorCommand, 'command', DATA_QOS)
        state = {'n': 0}

        def spam():  # every 2 ms, 0 V and 2 kV in turn, answering the newest block
            state['n'] += 1
            last = listener.blocks[-1].first_index + 31 if listener.blocks else 0
            pub.publish(ActuatorCommand(last_index=last, voltage=2000.0 * (state['n'] % 2)))

        rogue.create_timer(0.002, spam)
        # both rogues heard (one warning each), then 1.5 s of blocks
        assert spin_until(graph.executor, lambda: len(rig._arbiter.warned) == 2, timeout=20.0)
        start = len(listener.blocks)
        assert spin_until(graph.executor, lambda: len(listener.blocks) >= start + 48)
        assert listener.voltages(start) == [{1000.0}] * len(listener.blocks[start:])
        assert rig.commands_ignored > 300 and rig.watchdog_trips == 0
        # nor do the rogues keep a rig alive whose controller died: the watchdog's 0 V
        graph.silence(ctl)
        assert spin_until(graph.executor, lambda: rig.watchdog_trips == 1)
        n = len(listener.blocks)
        assert spin_until(graph.executor, lambda: len(listener.blocks) >= n + 10)
        assert listener.voltages(n + 1) == [{0.0}] * (len(listener.blocks) - n - 1)
    finally:
        rogue_process.kill()
        rogue_process.wait(timeout=10)


def test_the_first_node_heard_commands_and_a_later_one_is_ignored(
        graph, namespace, spin_until):
    rig = bench(graph, namespace, block_size=16)
    controller(graph, namespace, 1000.0, name='ctl')
    listener = Listener(graph, namespace)
    assert spin_until(graph.executor, lambda: len(listener.blocks) >= 10)
    controller(graph, namespace, 0.0, name='late')  # answers every block too, with 0 V
    assert spin_until(graph.executor, lambda: rig.commands_ignored >= 20)
    assert listener.voltages(1) == [{1000.0}] * (len(listener.blocks) - 1)
    assert rig.timeouts == 0 and rig.duplicate_answers == 0


def test_two_controllers_of_one_name_get_one_answer_per_block(graph, namespace, spin_until):
    # both answer every block: the first answer applies, the second is counted and dropped
    rig = bench(graph, namespace, block_size=16, duration=60 * 16 / 1024.0)
    controller(graph, namespace, 1000.0)
    controller(graph, namespace, 1500.0)
    listener = Listener(graph, namespace)
    assert spin_until(graph.executor, lambda: rig.finished and len(listener.blocks) == 60)
    spin_until(graph.executor, lambda: False, timeout=0.2)
    assert [b.first_index for b in listener.blocks] == list(range(0, 60 * 16, 16))
    assert all(v in ({1000.0}, {1500.0}) for v in listener.voltages(1))
    assert rig.duplicate_answers >= 58 and rig.commands_ignored == 0 and rig.timeouts == 0


def test_a_restarted_controller_is_accepted_again(ros_context, namespace, spin_until):
    # a controller process SIGKILLed and started again: the same node name, a new publisher
    # (one executor: the processes take the time, the executors are covered above)
    def start(voltage):
        return processes.start('de_controllers', 'constant_command', namespace,
                               subprocess.DEVNULL, f'voltage:={voltage}', remaps=['__node:=ctl'])

    graph = Graph(ros_context, 'events')
    rig = bench(graph, namespace, block_size=16, lockstep_timeout=0.05)
    listener = Listener(graph, namespace)
    child = start(1000.0)
    try:
        assert spin_until(graph.executor, lambda: len(listener.blocks) >= 10, timeout=20.0)
        child.kill()
        child.wait(timeout=10)
        assert spin_until(graph.executor, lambda: rig.safe_stops == 1)  # 0 V meanwhile
        child = start(1200.0)
        assert spin_until(graph.executor, lambda: {1200.0} in listener.voltages(), timeout=20.0)
        n = len(listener.blocks)
        assert spin_until(graph.executor, lambda: len(listener.blocks) >= n + 10)
        assert listener.voltages(n) == [{1200.0}] * (len(listener.blocks) - n)
        assert rig.commands_ignored == 0 and rig.commands_unidentified == 0
    finally:
        child.kill()
        child.wait(timeout=10)
        graph.close()


def test_de_run_names_the_controller_it_composed_as_the_commander():
    # was: whoever published command first on the domain took the bench
    from de_bringup.graph.parameters import node_parameters

    for controller_name in ('pi_controller', 'smc_controller', 'constant_command'):
        spec = RunSpec(nodes=(NodeSpec('bench'), NodeSpec(controller_name)), duration=1.0)
        assert node_parameters(spec, spec.nodes[0])['commander'] == controller_name
    named = RunSpec(nodes=(NodeSpec('bench', {'commander': '/lab/ctl'}),
                           NodeSpec('constant_command')), duration=1.0)
    assert node_parameters(named, named.nodes[0])['commander'] == '/lab/ctl'  # the user's
    alone = RunSpec(nodes=(NodeSpec('bench'),), duration=1.0)  # a controller started by hand
    assert 'commander' not in node_parameters(alone, alone.nodes[0])


def test_de_run_names_the_estimator_it_composed_as_the_controllers_source():
    # a strain publisher already on the domain (a replayed bag) must not feed the loop
    from de_bringup.graph.parameters import node_parameters

    for estimator, controller in (('fft_estimator', 'pi_controller'),
                                  ('ekf_estimator', 'smc_controller')):
        spec = RunSpec(nodes=(NodeSpec('bench'), NodeSpec(estimator), NodeSpec(controller)),
                       duration=1.0)
        assert node_parameters(spec, spec.nodes[2])['estimator'] == estimator
    by_hand = RunSpec(nodes=(NodeSpec('bench'), NodeSpec('pi_controller')), duration=1.0)
    assert 'estimator' not in node_parameters(by_hand, by_hand.nodes[1])


def test_a_command_publisher_already_there_does_not_take_a_de_run_rig(namespace, tmp_path):
    rogue = subprocess.Popen(
        [executable('de_controllers', 'constant_command'), '--ros-args', '-r',
         f'__ns:={namespace}', '-r', '__node:=rogue', '-p', 'voltage:=0.0'],
        env=os.environ.copy(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for line in rogue.stderr:  # up: it answers every voltage block from now on
            if 'answering every voltage block' in line:
                break
        done = de_run('bench', 'constant_command', '--namespace', namespace, '-p',
                      'bench:transducer=tube', '-p', 'bench:power_stage=hva', '-p',
                      'bench:block_size=32', '-p', 'constant_command:voltage=800.0',
                      '--duration', '2', '--bag', tmp_path / 'bag')
    finally:
        rogue.kill()
        rogue.wait(timeout=10)
    assert done.returncode == 0, done.stderr
    assert 'the first node heard' not in done.stderr
    from de_bringup.analysis.series import read_series

    v_p = read_series(tmp_path / 'bag', f'{namespace}/truth', ['voltage_p'])['voltage_p']
    # the composed controller's 800 V (776 V across the DE behind the amplifier's output
    # resistance), not the rogue's 0 V
    assert np.all(v_p[-32:] > 700.0), v_p[-32:]


def test_de_run_refuses_a_node_given_twice():
    nodes = (NodeSpec('bench'), NodeSpec('constant_command'), NodeSpec('constant_command'))
    with pytest.raises(RunError, match='constant_command given twice'):
        RunSpec(nodes=nodes, duration=1.0)
    done = de_run('bench', 'pi_controller', 'fft_estimator', 'pi_controller', '--duration', '1',
                  timeout=60)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        'de_run: error: pi_controller given twice: two nodes of one name in one namespace '
        '(two controllers would both command the bench); give each node once']


# -- what a controller may be told to command (the papers' hardware) -------------------------

@pytest.mark.parametrize('make, name, value', [
    ('de_controllers.pi_controller_node:PiControllerNode', 'output_max', 5000.0),  # a 2 kV tube
    ('de_controllers.pi_controller_node:PiControllerNode', 'output_min', -5000.0),
    ('de_controllers.smc_controller_node:SmcControllerNode', 'energy_max', 1.0),  # 27 mJ stack
    ('de_controllers.smc_controller_node:SmcControllerNode', 'voltage_max', 5000.0),
])
def test_controllers_refuse_limits_beyond_the_papers_hardware(ros_context, namespace, make,
                                                              name, value):
    import importlib

    from rclpy.exceptions import ParameterException

    module, cls = make.split(':')
    node_class = getattr(importlib.import_module(module), cls)
    with pytest.raises((ParameterException, ValueError), match=name):
        node_class(context=ros_context, namespace=namespace,
                   parameter_overrides=[Parameter(name, value=value)])
