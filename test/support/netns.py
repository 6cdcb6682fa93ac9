"""
Two hosts on one machine: two network namespaces joined by a veth pair (``10.231.64.1`` and
``.2``, a multicast route for DDS discovery, each its own ``lo``), processes started in either,
the link cut and restored. Needs root and iproute2 (:func:`require_netns` skips otherwise).
"""

import os
import shutil
import subprocess

import pytest

from support.processes import stop

ADDRESSES = ('10.231.64.1/24', '10.231.64.2/24')  # only inside the two namespaces
MULTICAST = '224.0.0.0/4'


def require_netns() -> None:
    """Skip the test, with the reason, where network namespaces cannot be made."""
    if shutil.which('ip') is None:
        pytest.skip('needs the ip tool (iproute2) to create network namespaces')
    if os.geteuid() != 0:
        pytest.skip('needs root to create network namespaces (ip netns add)')


def address(host: int) -> str:
    """Host ``host``'s address on the link (no prefix length)."""
    return ADDRESSES[host].split('/')[0]


class TwoHosts:
    """
    Two network namespaces joined by a veth pair: ``0`` and ``1``.

    :param tag: makes the namespace and interface names unique to this test run.
    """

    def __init__(self, tag: str) -> None:
        self.ns = (f'de{tag}a', f'de{tag}b')
        self.dev = (f'dv{tag}a', f'dv{tag}b')
        self._procs: list[subprocess.Popen] = []
        # not the session's loopback-only profile (root conftest.py): the link is the point
        self.env = {**{k: v for k, v in os.environ.items()
                       if k != 'FASTRTPS_DEFAULT_PROFILES_FILE'},
                    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'}

    @staticmethod
    def _ip(*args: str) -> None:
        subprocess.run(['ip', *args], check=True, capture_output=True, text=True, timeout=10)

    def open(self) -> None:
        for ns in self.ns:
            self._ip('netns', 'add', ns)
        self._ip('link', 'add', self.dev[0], 'type', 'veth', 'peer', 'name', self.dev[1])
        for ns, dev, cidr in zip(self.ns, self.dev, ADDRESSES):
            self._ip('link', 'set', dev, 'netns', ns)
            self._ip('-n', ns, 'addr', 'add', cidr, 'dev', dev)
            self._ip('-n', ns, 'link', 'set', 'lo', 'up')
        self.restore()

    def cut(self) -> None:
        """Take the link down at both ends (the kernel drops the routes over it)."""
        for ns, dev in zip(self.ns, self.dev):
            self._ip('-n', ns, 'link', 'set', dev, 'down')

    def restore(self) -> None:
        """Bring the link up with its multicast route, as a host's network setup would."""
        for ns, dev in zip(self.ns, self.dev):
            self._ip('-n', ns, 'link', 'set', dev, 'up')
            self._ip('-n', ns, 'route', 'replace', MULTICAST, 'dev', dev)

    def exec(self, host: int, argv: list[str], log, env: dict | None = None) -> subprocess.Popen:
        """Start ``argv`` in host ``host`` (stdout and stderr to ``log``); stopped by close."""
        proc = subprocess.Popen(['ip', 'netns', 'exec', self.ns[host], *argv],
                                env=self.env if env is None else env, stdout=log,
                                stderr=subprocess.STDOUT)
        self._procs.append(proc)
        return proc

    def close(self) -> None:
        for proc in self._procs:
            stop(proc)  # SIGINT: each closes what it writes
        for ns in self.ns:  # removing a namespace removes its end of the pair, and the pair
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True, timeout=10)


@pytest.fixture
def hosts():
    """A :class:`TwoHosts` set up for the test and removed after it (skipped where it cannot)."""
    require_netns()
    two = TwoHosts(str(os.getpid() % 100000))
    try:
        two.open()
    except subprocess.CalledProcessError as err:
        two.close()
        pytest.skip(f'cannot set up network namespaces: {" ".join(err.cmd)}: '
                    f'{err.stderr.strip()}')
    try:
        yield two
    finally:
        two.close()
