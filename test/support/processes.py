"""The tests' processes: installed executables (where ``ros2 run`` looks), the CLI runners."""

import functools
import os
from pathlib import Path
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix


def executable(package, name):
    """The installed path of ``package``'s console script ``name``."""
    return str(Path(get_package_prefix(package)) / 'lib' / package / name)


def start(package, name, namespace, log, *params, remaps=(), env=None):
    """Start node executable ``name`` in ``namespace`` with ``-p`` params, output to ``log``."""
    cmd = [executable(package, name), '--ros-args', '-r', f'__ns:={namespace}']
    for remap in remaps:
        cmd += ['-r', remap]
    for param in params:
        cmd += ['-p', param]
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                            env=os.environ.copy() if env is None else env)


def stop_all(procs, timeout=10.0):
    """SIGINT to every running process of ``procs``, wait ``timeout`` s each, then SIGKILL."""
    procs = list(procs)
    running = [proc for proc in procs if proc.poll() is None]
    for proc in running:
        proc.send_signal(signal.SIGINT)
    for proc in running:
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return [proc.returncode for proc in procs]


def stop(proc, timeout=10.0):
    """:func:`stop_all` of one process: its exit status."""
    return stop_all([proc], timeout)[0]


def wait_for(predicate, timeout=30.0, poll=0.05):
    """Poll ``predicate()`` every ``poll`` s until it holds (True) or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return False


def _tool_env(env, domain):
    env = os.environ.copy() if env is None else env
    return env if domain is None else {**env, 'ROS_DOMAIN_ID': str(domain)}


def run(cmd, timeout=120, env=None, domain=None, cwd=None):
    """Run ``cmd`` to its end: the completed process, output captured as text."""
    return subprocess.run([str(arg) for arg in cmd], capture_output=True, text=True,
                          timeout=timeout, env=_tool_env(env, domain), cwd=cwd)


def tool(name, *args, **kwargs):
    """Run de_bringup's ``name ARGS`` to its end (:func:`run`)."""
    return run([executable('de_bringup', name), *args], **kwargs)


def launch(name, *args, log=None, env=None, domain=None, cwd=None):
    """Start de_bringup's ``name ARGS``: output piped (text, see :func:`finish`) or to ``log``."""
    output = {'stdout': subprocess.PIPE, 'stderr': subprocess.PIPE, 'text': True}
    if log is not None:
        output = {'stdout': log, 'stderr': subprocess.STDOUT}
    return subprocess.Popen([executable('de_bringup', name), *map(str, args)], **output,
                            env=_tool_env(env, domain), cwd=cwd)


def finish(proc, timeout=120):
    """The completed process of a :func:`launch` with piped output."""
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


de_run = functools.partial(tool, 'de_run')
de_bag = functools.partial(tool, 'de_bag')
de_scenario = functools.partial(tool, 'de_scenario', timeout=300)
