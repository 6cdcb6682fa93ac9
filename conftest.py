"""
Test setup shared by every package's tests and test/: the ROS environment and helpers.

ROS tests run in-process on a private ``Context`` each, with nodes in a namespace of their
own, discovery kept on localhost and the ROS logs in a temporary directory.
"""

import itertools
import os
import tempfile
import time

import pytest

os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='de_ros_log_'))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# A distinct DDS domain per test run (./de test sets one; this covers a bare pytest).
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

_namespace_counter = itertools.count()


def pytest_configure(config):
    config.addinivalue_line('markers', 'ros: needs rclpy and the DDS middleware')
    config.addinivalue_line(
        'markers', 'slow: real-time or multi-host runs of tens of seconds; CI runs them, a '
                   'plain ./de test elsewhere skips them (pytest_collection_modifyitems)')


def _truthy(name: str) -> bool:
    return os.environ.get(name, '').strip().lower() in ('1', 'true', 'yes')


def pytest_collection_modifyitems(config, items):
    """
    Skip the ``slow`` tests in a plain run over test folders outside CI.

    So that ``./de test`` stays within 3 minutes on 2 cores. CI (``CI=true``: .ci/run runs
    ``./de test`` with it), ``DE_SLOW=1``, any ``-m`` expression, or a test file or test named
    on the command line runs them.
    """
    if _truthy('CI') or _truthy('DE_SLOW') or config.getoption('markexpr'):
        return
    if any(not os.path.isdir(arg.split('::')[0]) for arg in config.args):
        return
    skip = pytest.mark.skip(reason='slow: CI runs it; here DE_SLOW=1, -m slow or its file')
    for item in items:
        if item.get_closest_marker('slow') is not None:
            item.add_marker(skip)


@pytest.fixture
def ros_context():
    """A private, initialised rclpy Context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class RosGraph:
    """Nodes of one test on one executor; the fixture destroys them after the test."""

    def __init__(self, context) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []

    def add(self, node):
        """Spin ``node`` with the others; returns it."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def remove(self, node) -> None:
        """
        Take ``node`` off the executor and destroy it, as a node that dies mid-test.

        The executor may still run callbacks of ``node`` that were ready in its current wait
        set (it walks that set over several ``spin_once`` calls); a task made now runs only
        when the next wait set is built, without ``node``, so it is destroyed after that.
        """
        self.executor.remove_node(node)
        self.nodes.remove(node)
        drained = self.executor.create_task(lambda: None)
        deadline = time.monotonic() + 10.0
        while not drained.done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        node.destroy_node()

    def close(self) -> None:
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()


@pytest.fixture
def ros_graph(ros_context):
    """A :class:`RosGraph` on the test's private context, torn down after the test."""
    graph = RosGraph(ros_context)
    try:
        yield graph
    finally:
        graph.close()


@pytest.fixture
def namespace():
    """A namespace no other test of this run uses."""
    return f'/t{os.getpid()}_{next(_namespace_counter)}'


@pytest.fixture
def spin_until():
    """spin_until(executor, predicate, timeout) -> bool: spin until predicate() or timeout."""

    def spin(executor, predicate, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.01)
        return predicate()

    return spin


@pytest.fixture(scope='session', autouse=True)
def recorded_bags_stay_within_limits(tmp_path_factory):
    """After the session: every bag a test recorded stayed inside the hardware limits."""
    yield
    bags = sorted(p.parent for p in tmp_path_factory.getbasetemp().rglob('metadata.yaml'))
    if not bags:
        return
    from de_bringup.bag.storage import BagError
    from de_bringup.analysis.limits import check_bag

    violations = []
    for bag in bags:
        try:
            violations += check_bag(bag)
        except BagError:
            pass  # tests make broken bags on purpose; the bag tools' tests judge those
    assert not violations, 'limits crossed in recorded bags:\n' + '\n'.join(violations)
