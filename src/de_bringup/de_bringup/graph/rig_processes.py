"""
Rigs in processes of their own (``de_run --rigs N --rig-processes``): rig ``k`` a ``de_run`` child
in ``<namespace>/rig<k>`` on domain ``ROS_DOMAIN_ID + k - 1``, recording ``<bag>/rig<k>``.

Each domain valid (0 .. 232) and free (listened on ``--domain-check`` s first). One combined
progress line; exit 1 when a rig failed (named), 130 after a signal, 3 when a real-time rig fell
back, else 0 (docs/RUNNING.md, "Rigs in processes").
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
import yaml

from de_bringup.graph.children import parent_death_preexec
from de_bringup.graph.health import EXIT_FALLBACK
from de_bringup.graph.progress import factor_text
from de_bringup.graph.progress import progress_line
from de_bringup.graph.spec import check_bag_path
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec
from de_node_common.node_main import default_discovery
from de_node_common.node_main import StopSignals


# Wall s that ``--rig-processes`` listens for nodes on each rig's domain before any rig starts
# (``--domain-check``): a node already there is usually heard within 0.2 s; with both cores of
# a 2-core host busy, 12 probes of a bench on the domain heard it after 0.14-2.99 s (the rest of
# a DDS announcement or heartbeat period of 3 s), so the default leaves a margin past one.
DOMAIN_CHECK = 5.0

MAX_DOMAIN_ID = 232  # the largest ROS_DOMAIN_ID (ROS 2 docs, "The ROS_DOMAIN_ID", Linux)
STOP_WAIT = 10.0  # wall s a child gets to close its bag after SIGINT before SIGKILL

# A child's progress line (runner.progress_line): lockstep 'sim T / D s ...', real time
# 'wall W / D s   bench at T s ...'; and its last line 'de_run: T s sim in W s wall ...'.
_PROGRESS = re.compile(r'^(?:sim\s+(?P<sim>[0-9.]+) / |wall\s+[0-9.]+ / \S+ s\s+bench at '
                       r'(?P<bench>[0-9.]+) s)')
_DONE = re.compile(r'^de_run: (?P<sim>[0-9.e+-]+) s sim in (?P<wall>[0-9.]+) s wall')


def progress_sim_time(line: str) -> float | None:
    """The sim time, s, of a child's progress line; None for any other line."""
    found = _PROGRESS.match(line)
    if found is None:
        return None
    return float(found.group('sim') or found.group('bench'))


def rig_domains(base: str, rigs: int) -> tuple[int, ...]:
    """Each rig's DDS domain, ``ROS_DOMAIN_ID`` + k - 1; RunError if not in 0 .. 232."""
    try:
        first = int(base or 0)
    except ValueError:
        raise RunError(f'ROS_DOMAIN_ID={base!r} is not a whole number') from None
    last = first + rigs - 1
    if first < 0 or last > MAX_DOMAIN_ID:
        msg = (f'{rigs} rig processes on ROS_DOMAIN_ID {first} .. {last}: a domain id must be '
               f'0 .. {MAX_DOMAIN_ID}; set ROS_DOMAIN_ID to 0 .. {MAX_DOMAIN_ID - rigs + 1}')
        raise RunError(msg)
    return tuple(range(first, last + 1))


def nodes_on_domains(domains: tuple[int, ...], listen: float = DOMAIN_CHECK) -> dict:
    """Full names of the nodes found on each domain within ``listen`` wall s."""
    probes = []
    try:
        for domain in domains:
            context = Context()
            rclpy.init(context=context, domain_id=domain,
                       signal_handler_options=SignalHandlerOptions.NO)
            probes.append((domain, context, Node(
                'de_run_domain_check', context=context, enable_rosout=False,
                start_parameter_services=False)))
        found = {domain: set() for domain in domains}
        deadline = time.monotonic() + listen
        while time.monotonic() < deadline and not all(found.values()):
            time.sleep(0.05)  # discovery runs on the middleware's threads
            for domain, _, node in probes:
                found[domain] |= {f'{ns.rstrip("/")}/{name}'
                                  for name, ns in node.get_node_names_and_namespaces()
                                  if name != node.get_name()}
        return {domain: sorted(nodes) for domain, nodes in found.items()}
    finally:
        for _, context, node in probes:
            node.destroy_node()
            rclpy.try_shutdown(context=context)


def child_command(spec: RunSpec, scratch: Path, tolerate_fallbacks: bool = False) -> list[str]:
    """The ``de_run`` command line of the one rig ``spec`` (parameters in ``scratch``)."""
    from ament_index_python.packages import get_package_prefix

    exe = Path(get_package_prefix('de_bringup')) / 'lib' / 'de_bringup' / 'de_run'
    cmd = [str(exe), *(n.executable for n in spec.nodes), '--duration', repr(spec.duration),
           '--storage', spec.storage, '--segment-duration', repr(spec.segment_duration)]
    if spec.namespace:
        cmd += ['--namespace', spec.namespace]
    if spec.bag is not None:
        cmd += ['--bag', str(spec.bag)]
    if spec.topics is not None:
        cmd += ['--topics', *spec.topics]
    if spec.separate_processes:
        cmd.append('--separate-processes')
    if spec.realtime:
        cmd.append('--realtime')
    cmd += ['--scheduling', spec.scheduling]
    if tolerate_fallbacks:
        cmd.append('--tolerate-fallbacks')
    for node in spec.nodes:
        if node.parameters:
            rig = spec.namespace.strip('/').replace('/', '_')
            path = scratch / f'{rig}_{node.executable}.yaml'
            path.write_text(yaml.safe_dump(dict(node.parameters)))
            cmd += ['--params-file', f'{node.executable}:{path}']
    return cmd


@dataclasses.dataclass
class _Rig:
    """One rig's child process and what its output said."""

    name: str  # rig1, ...
    domain: int
    proc: subprocess.Popen
    readers: list[threading.Thread]
    sim: float = 0.0  # s, from its latest progress line
    end: float | None = None  # monotonic s of its last line
    wall: float | None = None  # s, its wall time from its release to its end
    error: str = ''  # its latest 'error' line (stderr), else its latest stderr line

    def finished(self) -> bool:
        return self.proc.poll() is not None and not any(t.is_alive() for t in self.readers)


def _read_lines(stream, index: int, kind: str, lines: queue.Queue) -> None:
    for line in stream:
        lines.put((index, kind, line.rstrip('\n'), time.monotonic()))
    stream.close()


def run_rig_processes(specs: tuple[RunSpec, ...], domains: tuple[int, ...], *,
                      log: Callable[[str], None] = print,
                      err: Callable[[str], None] = lambda line: print(line, file=sys.stderr),
                      progress_every: float = 2.0, domain_check: float = DOMAIN_CHECK,
                      tolerate_fallbacks: bool = False) -> int:
    """
    Run each of ``specs`` as a ``de_run`` child on its domain; returns the exit status (module
    docstring).

    :param log: the combined output; ``err``: the children's stderr.
    :param domain_check: wall s to listen on each domain before any child starts.
    :raises RunError: a domain is taken or the bag directory cannot be made (no child started).
    """
    discovery = default_discovery()  # before the probes, and before the children inherit it
    log(discovery)
    taken = {d: nodes for d, nodes in nodes_on_domains(domains, domain_check).items() if nodes}
    if taken:
        msg = '; '.join(f'ROS_DOMAIN_ID {d} is in use ({", ".join(nodes[:3])}'
                        f'{" ..." if len(nodes) > 3 else ""})' for d, nodes in taken.items())
        raise RunError(f'{msg}: each rig needs a free domain; set ROS_DOMAIN_ID to another base')
    bags = {spec.bag.parent for spec in specs if spec.bag is not None}
    for bag in bags:
        check_bag_path(bag)
        bag.mkdir(parents=True)
    stop = StopSignals().install()
    lines: queue.Queue = queue.Queue()
    die_with_parent = parent_death_preexec()
    rigs: list[_Rig] = []
    with tempfile.TemporaryDirectory(prefix='de_run_rigs_') as scratch:
        try:
            for k, (spec, domain) in enumerate(zip(specs, domains)):
                env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'PYTHONUNBUFFERED': '1'}
                proc = subprocess.Popen(child_command(spec, Path(scratch), tolerate_fallbacks), env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, preexec_fn=die_with_parent)
                readers = [threading.Thread(target=_read_lines, args=(s, k, kind, lines),
                                            daemon=True)
                           for s, kind in ((proc.stdout, 'out'), (proc.stderr, 'err'))]
                for reader in readers:
                    reader.start()
                rigs.append(_Rig(spec.namespace.rsplit('/', 1)[-1], domain, proc, readers))
                log(f'{rigs[-1].name}: {spec.namespace} on ROS_DOMAIN_ID {domain} '
                    f'(pid {proc.pid})' + (f', bag {spec.bag}' if spec.bag else ''))
            interrupted = _follow(rigs, specs[0], lines, stop, log, err, progress_every,
                                  discovery)
        finally:
            stop.restore()
            _stop(rigs)
    return _report(rigs, specs, interrupted, log, err)


def _follow(rigs, spec, lines, stop, log, err, progress_every, discovery) -> bool:
    """
    Pass the children's lines on until all ended, with one progress line; True if interrupted.
    """
    first_release = last_report = None
    while not all(rig.finished() for rig in rigs) or not lines.empty():
        if stop.requested:
            log('interrupted: stopping every rig (each closes its bag)')
            return True
        try:
            index, kind, line, t = lines.get(timeout=0.1)
        except queue.Empty:
            index = None
        if index is not None:
            rig = rigs[index]
            sim = progress_sim_time(line) if kind == 'out' else None
            done = _DONE.match(line) if kind == 'out' else None
            if sim is not None or line == discovery:
                rig.sim = rig.sim if sim is None else sim
                continue
            if kind == 'out' and 'released' in line:
                first_release = last_report = first_release or t
            if done is not None:
                rig.sim, rig.wall, rig.end = float(done.group('sim')), float(done.group('wall')), t
            if kind == 'err' and line.strip():
                if 'error' in line or 'fell back' in line or not rig.error:
                    rig.error = line.strip()
                err(f'{rig.name}: {line}')
            else:
                log(f'{rig.name}: {line}')
        now = time.monotonic()
        running = [r for r in rigs if r.end is None and r.proc.poll() is None]
        if progress_every and running and last_report and now - last_report >= progress_every:
            last_report = now
            sims = [spec.duration if r.end is not None else r.sim
                    for r in rigs if r.end is not None or r in running]
            wall = now - first_release
            line = progress_line(min(sims), spec.duration, wall, lockstep=spec.lockstep)
            if spec.lockstep:
                line += (f'   (slowest of {len(sims)} rigs; aggregate '
                         f'{factor_text(sum(sims) / wall)} x real time)')
            log(line)
    return False


def _stop(rigs: list[_Rig]) -> None:
    """SIGINT to every child still running, then wait for it (SIGKILL after ``STOP_WAIT``)."""
    for rig in rigs:
        if rig.proc.poll() is None:
            rig.proc.send_signal(signal.SIGINT)
    deadline = time.monotonic() + STOP_WAIT
    for rig in rigs:
        try:
            rig.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            rig.proc.kill()
            rig.proc.wait()
        for reader in rig.readers:
            reader.join(timeout=1.0)


def _report(rigs, specs, interrupted, log, err) -> int:
    """The last lines: the span and aggregate of the rigs that completed, each failure."""
    # a real-time rig whose loop fell back ran to its end: its bag is complete
    done = [r for r in rigs if r.proc.returncode in (0, EXIT_FALLBACK) and r.end is not None]
    fell_back = [r for r in done if r.proc.returncode == EXIT_FALLBACK]
    failed = [r for r in rigs if r not in done]
    if interrupted:
        log(f'de_run: interrupted; {len(done)} of {len(rigs)} rigs had completed')
        return 130
    if done:
        span = max(r.end for r in done) - min(r.end - r.wall for r in done)
        sim = specs[0].duration
        bags = [str(s.bag) for s, r in zip(specs, rigs) if r in done and s.bag is not None]
        aggregate = factor_text(len(done) * sim / span)
        log(f'de_run: {len(done)} rig{"s" if len(done) > 1 else ""} x {sim:g} s sim in '
            f'{span:.3f} s wall from the first bench release to the last end (aggregate '
            f'{aggregate} x real time)' + (f'; bags {", ".join(bags)}' if bags else ''))
    for rig in failed:
        err(f'de_run: error: {rig.name} (ROS_DOMAIN_ID {rig.domain}) exited with status '
            f'{rig.proc.returncode}: {rig.error or "no output"}')
    for rig in fell_back:
        err(f'de_run: {rig.name} (ROS_DOMAIN_ID {rig.domain}): '
            f'{rig.error.removeprefix("de_run: ")}')
    if failed and done:
        err(f'de_run: the other rigs completed: {", ".join(r.name for r in done)}')
    return 1 if failed else EXIT_FALLBACK if fell_back else 0
