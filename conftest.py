"""
Test setup shared by every package's tests and test/: the ROS environment and helpers.

ROS tests run in-process on a private ``Context`` each, with nodes in a namespace of their
own, DDS kept on the loopback interface (UDP, no shared memory: see below) and the ROS logs in
a temporary directory.
"""

import itertools
import os
from pathlib import Path
import tempfile
import time

import pytest

os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='de_ros_log_'))


def _truthy(name: str) -> bool:
    return os.environ.get(name, '').strip().lower() in ('1', 'true', 'yes')


# The session's DDS, this process and every process a test starts (they inherit the
# environment): UDP on the loopback interface only, no shared memory. With LOCALHOST discovery
# rmw_fastrtps adds Fast DDS's shared-memory transport, and the tests SIGKILL DDS processes on
# purpose: a killed peer's segments stay in /dev/shm and the process that shared them can crash
# later in Fast DDS (SIGSEGV in SharedMemChannelResource::release; docs/SAFETY.md), taking the
# session with it. SUBNET discovery with this profile stays on 127.0.0.1. DE_TEST_SHM=1 runs the
# session on the nodes' own default instead (LOCALHOST, shared memory); test_smoke_graph.py
# runs one scenario on that default either way.
LOOPBACK_UDP_PROFILE = Path(__file__).resolve().parent / 'test' / 'fastdds_loopback_udp.xml'
if _truthy('DE_TEST_SHM'):
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
else:
    os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(LOOPBACK_UDP_PROFILE)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'SUBNET'
# A distinct DDS domain per test run (./de test sets one; this covers a bare pytest).
os.environ.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))

_namespace_counter = itertools.count()


def pytest_configure(config):
    _keep_crash_reports_on_the_terminal()
    config.addinivalue_line('markers', 'ros: needs rclpy and the DDS middleware')
    config.addinivalue_line(
        'markers', 'slow: real-time or multi-host runs of tens of seconds; CI runs them, a '
                   'plain ./de test elsewhere skips them (pytest_collection_modifyitems)')


def _keep_crash_reports_on_the_terminal() -> None:
    """
    Route ``faulthandler.enable()`` without a file to the terminal's stderr.

    rclpy's ``EventsExecutor()`` calls it, and inside a test ``sys.stderr`` is pytest's capture
    file, lost with a crashed process: a segfault in the middleware then printed nothing, not
    even which test. Here (pytest_configure, capture suspended) fd 2 is the terminal, as for
    pytest's own faulthandler plugin.
    """
    import faulthandler

    terminal = os.dup(2)
    enable = faulthandler.enable

    def enable_on_terminal(file=None, all_threads=True):
        return enable(file=terminal if file is None else file, all_threads=all_threads)

    faulthandler.enable = enable_on_terminal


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
    from de_rosbag.typestore import BagError
    from de_bringup.analysis.limits import check_bag

    violations = []
    for bag in bags:
        try:
            violations += check_bag(bag)
        except BagError:
            pass  # tests make broken bags on purpose; the bag tools' tests judge those
    assert not violations, 'limits crossed in recorded bags:\n' + '\n'.join(violations)
