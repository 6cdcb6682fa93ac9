"""
``de_live`` serves a running rig over the Foxglove WebSocket protocol: a client written here
from the protocol's published description (not the foxglove SDK) sees the rig's topics
advertised with their ros2msg schemas, subscribes, and decodes exactly the messages the bag
of the same run holds; the per-sample series carries each block's samples at their times.
"""

import json
import os
from pathlib import Path
import queue
import re
import struct
import subprocess
import threading
import time

from mcap.reader import make_reader
import pytest

from support.processes import executable

pytestmark = pytest.mark.ros

# The protocol's name as the Foxglove SDK's server speaks it, and its older name.
SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']
MESSAGE_DATA = 0x01  # server binary opcode: uint32 subscription id, uint64 log time, payload



def start_live(namespace, *args):
    proc = subprocess.Popen([executable('de_bringup', 'de_live'), '--namespace', namespace,
                             '--port', '0', *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=os.environ.copy())
    lines = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout],
                     daemon=True).start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=1)
        except queue.Empty:
            continue
        found = re.search(r'ws://[\d.]+:(\d+)', line)
        if found:
            return proc, int(found.group(1)), lines
    proc.kill()
    pytest.fail('de_live did not say where it serves within 30 s')


class Client:
    """A Foxglove WebSocket client: advertisements in, subscriptions out, messages kept."""

    def __init__(self, port, wanted):
        self.url, self.wanted, self.channels, self.subscribed = (
            f'ws://127.0.0.1:{port}', wanted, {}, {})
        self.messages = {topic: [] for topic in wanted}
        self.stop, self.connected = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.connected.wait(timeout=10), 'no connection to de_live'

    def _run(self):
        from websockets.sync.client import connect
        with connect(self.url, subprotocols=SUBPROTOCOLS) as socket:
            self.connected.set()
            while not self.stop.is_set():
                try:
                    frame = socket.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - the server went away: the test judges
                    return
                if isinstance(frame, bytes):
                    opcode, sub_id, log_time = struct.unpack_from('<BIQ', frame)
                    if opcode == MESSAGE_DATA:
                        self.messages[self.subscribed[sub_id]].append((log_time, frame[13:]))
                    continue
                message = json.loads(frame)
                for channel in message.get('channels', []) if message.get('op') == 'advertise' \
                        else []:
                    self.channels[channel['topic']] = channel
                    if channel['topic'] in self.wanted:
                        sub_id = len(self.subscribed) + 1
                        self.subscribed[sub_id] = channel['topic']
                        socket.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                            {'id': sub_id, 'channelId': channel['id']}]}))

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)


def bag_blocks(bag, topic):
    """{first_index: data} of a SampleBlock topic in the run's MCAP, read with the mcap library."""
    from de_interfaces.msg import SampleBlock
    from rclpy.serialization import deserialize_message
    blocks = {}
    (path,) = Path(bag).glob('*.mcap')
    with open(path, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(topics=[topic]):
            block = deserialize_message(message.data, SampleBlock)
            blocks[block.first_index] = list(block.data)
    return blocks


def test_a_client_decodes_what_the_bag_holds(namespace, tmp_path):
    from de_interfaces.msg import SampleBlock
    from rclpy.serialization import deserialize_message
    live, port, lines = start_live(namespace)
    voltage = f'{namespace}/voltage'
    bag = tmp_path / 'run'
    client = None
    try:
        client = Client(port, {voltage, voltage + '/samples'})
        run = subprocess.run(
            [executable('de_bringup', 'de_run'), 'bench', 'constant_command', '--realtime',
             '--duration', '6', '--namespace', namespace, '--bag', str(bag),
             '--tolerate-fallbacks',  # a watchdog trip on a loaded host: not what is judged
             '-p', 'constant_command:voltage=100.0'],
            capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, run.stdout + run.stderr
    finally:  # de_live stopped whatever failed: a server left running holds the test's domain
        if client is not None:
            client.close()
        live.terminate()
        try:
            live.wait(timeout=20)
        except subprocess.TimeoutExpired:
            live.kill()
            live.wait()
    channel = client.channels[voltage]
    assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
    assert channel['schemaName'] == 'de_interfaces/msg/SampleBlock'
    assert 'uint64 first_index' in channel['schema']
    recorded = bag_blocks(bag, voltage)
    served = [deserialize_message(payload, SampleBlock)
              for _, payload in client.messages[voltage]]
    # The client subscribes once the topic is advertised (discovery, a second at most): it
    # sees all but the run's first blocks, each exactly as recorded.
    assert len(served) >= 0.5 * len(recorded) > 0, (len(served), len(recorded))
    for block in served:
        assert list(block.data) == recorded[block.first_index]
    samples = [(t, json.loads(payload)) for t, payload in client.messages[voltage + '/samples']]
    assert len(samples) >= 0.5 * sum(len(d) for d in recorded.values())
    by_index = {first + k: value for first, data in recorded.items()
                for k, value in enumerate(data)}
    for _, sample in samples:
        assert sample['value'] == by_index[sample['index']]
    times = [t for t, _ in samples]
    assert times == sorted(times)  # each sample at its own time, in order
    assert abs((times[-1] - times[0]) * 1e-9 - (samples[-1][1]['index']
                                                 - samples[0][1]['index']) / 1024.0) < 1e-6


def test_the_layout_names_the_rig_topics_and_bad_flags_are_one_line(tmp_path):
    layout = tmp_path / 'rig.json'
    done = subprocess.run([executable('de_bringup', 'de_live'), '--namespace', '/act1',
                           '--layout', str(layout)], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    paths = [p['value'] for panel in json.loads(layout.read_text())['configById'].values()
             for p in panel['paths']]
    assert '/act1/voltage/samples.value' in paths and '/act1/strain.displacement' in paths
    bad = subprocess.run([executable('de_bringup', 'de_live'), '--port', '70000'],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and 'not a TCP port' in bad.stderr
    assert 'Traceback' not in bad.stderr
