"""
The live view's cost on the rig: the tube loop in lockstep, recorded, with ``de_live`` serving
it to a Foxglove WebSocket client subscribed to every channel, against the same loop without them;
the server's CPU per sim second and the messages the client received of those recorded.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
from pathlib import Path
import re
import subprocess
import threading
import time

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.scaling import cpu_seconds
from benchmarks.session import BenchmarkSession
from de_bringup.graph.spec import RunError
from de_bringup.graph.spec import RunSpec

SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']  # the SDK's name, its older one
LIVE_CORE_SHARE = 0.1  # of one core: what the view may take beside a real-time rig
DISCOVERED = 8  # channels: the tube loop's data topics (voltage, current, ..., their samples)
DISCOVERY_WAIT = 60.0  # s


def _live_executable() -> Path:
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix('de_bringup')) / 'lib' / 'de_bringup' / 'de_live'


def count_frames(port: int, connected, stop, frames, channels) -> None:
    """
    A Foxglove WebSocket client (a process of its own: in the rig's process its GIL would be
    the rig's cost): subscribe to every channel advertised, count the binary frames.
    """
    from websockets.sync.client import connect

    with connect(f'ws://127.0.0.1:{port}', subprotocols=SUBPROTOCOLS) as socket:
        connected.set()
        while not stop.is_set():
            try:
                frame = socket.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the server went away: the counts say so
                return
            if isinstance(frame, bytes):
                frames.value += 1
                continue
            message = json.loads(frame)
            if message.get('op') != 'advertise':
                continue
            subscriptions = [{'id': c['id'], 'channelId': c['id']}
                             for c in message.get('channels', [])]
            channels.value += len(subscriptions)
            socket.send(json.dumps({'op': 'subscribe', 'subscriptions': subscriptions}))


class SubscribeAll:
    """:func:`count_frames` in a process of its own; ``frames`` and ``channels`` so far."""

    def __init__(self, port: int) -> None:
        ctx = multiprocessing.get_context('spawn')
        self._connected, self._stop = ctx.Event(), ctx.Event()
        self._frames, self._channels = ctx.Value('q', 0), ctx.Value('q', 0)
        self._proc = ctx.Process(target=count_frames, daemon=True, args=(
            port, self._connected, self._stop, self._frames, self._channels))
        self._proc.start()
        if not self._connected.wait(timeout=30.0):
            self._proc.kill()
            raise RunError(f'live: no client connection to de_live on port {port}')

    @property
    def frames(self) -> int:
        return self._frames.value

    @property
    def channels(self) -> int:
        return self._channels.value

    def close(self) -> None:
        self._stop.set()
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()


@contextlib.contextmanager
def live_view(session: BenchmarkSession):
    """``de_live`` on the session's domain (port chosen by it) and a client subscribed to all."""
    proc = subprocess.Popen([str(_live_executable()), '--port', '0'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    port = None
    deadline = time.monotonic() + 30.0
    while port is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        found = re.search(r'ws://[\d.]+:(\d+)', line)
        port = int(found.group(1)) if found else None
    if port is None:
        proc.kill()
        raise RunError('live: de_live did not say where it serves within 30 s')
    threading.Thread(target=proc.stdout.read, daemon=True).start()  # drain its log
    client = SubscribeAll(port)
    try:
        yield proc, client
    finally:
        client.close()
        proc.terminate()
        try:
            proc.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def measure_live(session: BenchmarkSession) -> list[Row]:
    """The loop's real-time factor with the live view against without, its CPU, its deliveries."""
    duration = 5.0 if session.quick else 60.0
    loop = session.tube_loop()
    # both recorded: the recorder's own cost (benchmarks/recorder.py) is not the view's
    bare = session.run('live_off', RunSpec(nodes=loop, duration=duration,
                                           bag=session.bag('live_off')))
    with live_view(session) as (proc, client):
        # short runs first, until de_live has advertised the rig's topics: it looks once a
        # second and keeps its subscriptions, so the measured run is served from its first
        # block (one lockstep run can end within the second on a quiet host)
        deadline = time.monotonic() + DISCOVERY_WAIT
        while client.channels < DISCOVERED and time.monotonic() < deadline:
            session.run('live_discovery', RunSpec(nodes=loop, duration=2.0))
            time.sleep(1.0)
        if client.channels < DISCOVERED:
            raise RunError(f'live: de_live advertised {client.channels} channel(s) of the rig in '
                           f'{DISCOVERY_WAIT:g} s (expected at least {DISCOVERED})')
        stat = Path(f'/proc/{proc.pid}/stat')
        session.log(f'live: de_live serving {client.channels} channels to a client '
                    'subscribed to all')
        cpu0 = cpu_seconds(stat)
        served = session.run('live_on', RunSpec(nodes=loop, duration=duration,
                                                bag=session.bag('live')))
        cpu = cpu_seconds(stat) - cpu0
        time.sleep(0.5)  # the last frames on their way to the client
        frames = client.frames
    recorded = sum(served.counts.values())
    return [
        row('live_rtf', served.real_time_factor, 'x real time', bare.real_time_factor,
            'the same loop without the live view',
            note=f'tube loop in lockstep, one process, {duration:g} s sim; de_live and its client '
                 'in processes of their own: in lockstep all three share the cores, so the ratio '
                 'is their contention, not a real-time rig\'s loss'),
        row('live_server_cpu', cpu / served.sim_time * 1e3, 'ms CPU per sim s', 1e3,
            'one core for a sim s in real time', high=LIVE_CORE_SHARE, on='ratio',
            note='de_live process CPU (/proc, all threads) during the run; ratio = the share of '
                 'one core it takes beside a rig in real time'),
        row('live_frames_served', frames, 'frames', recorded,
            'messages the recorder wrote on the rig topics',
            note=f'{client.channels} channels advertised; the per-sample series add one '
                 'frame per sample, so the ratio exceeds 1 when the server keeps up'),
    ]
