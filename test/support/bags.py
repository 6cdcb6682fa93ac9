"""Segmented test bags: /current SampleBlocks of zeros, each received at its first sample."""

import os
import subprocess
import sys
import textwrap

from de_interfaces.msg import SampleBlock
from rclpy.serialization import serialize_message

from de_rosbag.writer import BagWriter
from de_rosbag.typestore import make_typestore


def write_segmented(path, storage='mcap', seconds=3.5, size=4, segment=1.0, close=True,
                    rate=1000):
    """``seconds`` of ``size``-sample blocks at ``rate`` Hz in ``segment`` s segments."""
    writer = BagWriter(path, storage, make_typestore(), segment_duration=segment)
    writer.add_topic('/current', 'de_interfaces/msg/SampleBlock')
    for b in range(int(seconds * rate / size)):
        stamp = b * size * 1_000_000_000 // rate
        msg = SampleBlock(first_index=b * size, sample_rate=float(rate), data=[0.0] * size)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        assert writer.write('/current', stamp, serialize_message(msg))
    if close:
        writer.close()
    return writer


def kill_while_writing(bag, seconds, size=4, storage='mcap', segment=1.0, rate=1000):
    """:func:`write_segmented` in a child process that ends as SIGKILL leaves it (no close)."""
    code = textwrap.dedent(f"""
        import os, sys
        sys.path[:0] = {sys.path!r}
        from support.bags import write_segmented
        write_segmented({str(bag)!r}, {storage!r}, {seconds}, {size}, {segment}, False,
                        {rate})
        os._exit(0)  # no close, no flush of Python's buffers: what SIGKILL leaves
        """)
    subprocess.run([sys.executable, '-c', code], check=True, env=os.environ.copy(), timeout=120)
