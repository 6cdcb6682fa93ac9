"""
Recorder throughput: every publish of the tube loop counted at the publisher against what
the recorder wrote, the recorder's share of the process CPU, and of a profiled run.
"""

from __future__ import annotations

import collections
import contextlib
import time

from benchmarks.report import row
from benchmarks.report import Row
from benchmarks.session import BenchmarkSession
from de_bringup.graph.runner import run
from de_bringup.graph.spec import RunSpec


@contextlib.contextmanager
def count_publishes():
    """Count every ``Publisher.publish`` of this process per topic while the block runs."""
    from rclpy.publisher import Publisher

    counts: collections.Counter = collections.Counter()
    names: dict[int, str] = {}
    original = Publisher.publish

    def publish(self, msg) -> None:
        key = id(self)
        name = names.get(key)
        if name is None:
            name = names[key] = self.topic_name
        counts[name] += 1
        original(self, msg)

    Publisher.publish = publish
    try:
        yield counts
    finally:
        Publisher.publish = original


def measure_recorder(session: BenchmarkSession) -> list[Row]:
    """Messages recorded of those published, the recorder's CPU share and callback time."""
    duration = 5.0 if session.quick else 60.0
    loop = session.tube_loop()
    c0 = time.process_time()
    bare = session.run('recorder_off', RunSpec(nodes=loop, duration=duration))
    cpu_off = (time.process_time() - c0) / bare.sim_time
    c0 = time.process_time()
    with count_publishes() as published:
        rec = session.run('recorder_on', RunSpec(nodes=loop, duration=duration,
                                                 bag=session.bag('recorder')))
    cpu_on = (time.process_time() - c0) / rec.sim_time
    sent = {t: published.get(t, 0) for t in rec.counts}
    lost = {t: n - rec.counts[t] for t, n in sent.items() if n != rec.counts[t]}
    rows = [row('recorder_messages_recorded', sum(rec.counts.values()), 'messages',
                sum(sent.values()), 'messages published on the recorded topics',
                low=1.0, on='ratio',
                note=(f'lost per topic: {lost}' if lost else 'none lost')
                + f'; {len(sent)} topics, {duration:g} s sim at '
                  f'{rec.real_time_factor:.3g}x real time')]
    rows.append(row('recorder_process_cpu', cpu_on * 1e3, 'ms CPU per sim s', cpu_off * 1e3,
                    'the same loop without the recorder',
                    note=f'recorder share of the process CPU: 1 - without / with = '
                         f'{1.0 - cpu_off / cpu_on:.1%}; time.process_time, all threads'))
    rows.append(row('recorder_rtf', rec.real_time_factor, 'x real time',
                    bare.real_time_factor, 'the same loop without the recorder',
                    note='one process'))
    short = 2.0 if session.quick else 10.0
    spec = RunSpec(nodes=loop, duration=short, bag=session.bag('recorder_profiled'))
    session.log(f'recorder_profiled: {short:g} s sim under cProfile ...')
    _, stats = session.profiled('recorder_profiled', lambda: run(spec, log=lambda _: None))
    total = max(s[3] for s in stats.stats.values())  # cumulative of the outermost call
    own = sum(s[3] for (file, _, func), s in stats.stats.items()
              if file.endswith('recorder_node.py') and func == 'on_message')
    rows.append(row('recorder_callback_time', own, 's (cProfile)', total,
                    'the whole profiled run, s',
                    note=f'ratio = the share of the recorder callbacks (on_message, '
                         f'cumulative) in a {short:g} s sim run under cProfile'))
    return rows
