"""
Message deliveries per block of a graph (publishes x matched subscriptions, the recorder and
monitor included), the cost of one delivery on the smoke loop, the ratio deliveries alone
would give, and the CPU per block inside each node's callbacks.
"""

from __future__ import annotations

import collections
import contextlib
import time

from benchmarks.report import row
from benchmarks.report import Row
from de_bringup.graph.spec import RunResult
from de_node_common.topics import CLOCK

_PUBLISHES = 'publishes'  # (_PUBLISHES, topic): the publish counts beside the deliveries


@contextlib.contextmanager
def count_deliveries():
    """
    Count, per topic, every ``Publisher.publish`` of this process times the subscriptions
    matched to its publisher at that moment (``get_subscription_count``): the deliveries.
    """
    from rclpy.publisher import Publisher

    deliveries: collections.Counter = collections.Counter()
    original = Publisher.publish

    def publish(self, msg) -> None:
        deliveries[self.topic_name] += self.get_subscription_count()
        deliveries[_PUBLISHES, self.topic_name] += 1
        original(self, msg)

    Publisher.publish = publish
    try:
        yield deliveries
    finally:
        Publisher.publish = original


@contextlib.contextmanager
def callback_cpu():
    """
    Add up, per node name, the CPU time (of the calling thread, ns) spent inside every
    subscription callback of the nodes that create their subscriptions while this is active.
    """
    from rclpy.node import Node

    spent: collections.Counter = collections.Counter()
    original = Node.create_subscription

    def create_subscription(self, msg_type, topic, callback, *args, **kwargs):
        name = self.get_name()

        def timed(msg) -> None:
            t0 = time.thread_time_ns()
            try:
                callback(msg)
            finally:
                spent[name] += time.thread_time_ns() - t0

        return original(self, msg_type, topic, timed, *args, **kwargs)

    Node.create_subscription = create_subscription
    try:
        yield spent
    finally:
        Node.create_subscription = original


def per_block(deliveries: collections.Counter) -> float:
    """Deliveries per block of a counted run (a block: a ``/clock`` publish of the bench)."""
    total = sum(n for key, n in deliveries.items() if isinstance(key, str))
    return total / deliveries[_PUBLISHES, CLOCK]


def delivery_rows(tag: str, loop: RunResult, smoke: RunResult, blocks: int,
                  loop_per_block: float, smoke_per_block: float,
                  counted_deliveries: bool = True) -> list[Row]:
    """
    The deliveries row (loop against smoke loop, the cost of one delivery) and the measured
    real-time-factor ratio beside the one deliveries alone would give; ``counted_deliveries``
    False: the deliveries row is shown already.
    """
    cost = smoke.wall_time / blocks / smoke_per_block  # s per delivery
    expected = smoke_per_block / loop_per_block
    measured = loop.real_time_factor / smoke.real_time_factor
    rows = []
    if counted_deliveries:
        rows.append(row(f'{tag}_deliveries_per_block', loop_per_block, 'deliveries/block',
                        smoke_per_block, 'smoke loop, same graph mode',
                        note='publishes x matched subscriptions (recorder and run monitor '
                             'included), counted in one process'))
    rows.append(row(f'{tag}_delivery_bound', measured, 'of its smoke loop', expected,
                    'expected if deliveries only',
                    note=f'measured rtf ratio beside smoke/loop deliveries per block; one '
                         f'delivery costs {cost * 1e6:.3g} us here (smoke loop wall per '
                         f'block / its deliveries); ratio 1: the gap is the deliveries'))
    return rows



def callback_row(tag: str, loop: RunResult, smoke: RunResult, blocks: int,
                 loop_cpu: dict[str, float], smoke_cpu: dict[str, float],
                 loop_per_block: float, smoke_per_block: float) -> Row:
    """
    CPU per block inside the nodes' callbacks (``*_cpu``: us per block per node), loop against
    smoke loop; the note sets the loop's wall per block predicted from the smoke loop's (its
    deliveries at the smoke cost, plus the extra callback CPU) beside the measured one.
    """
    loop_wall, smoke_wall = (r.wall_time / blocks * 1e6 for r in (loop, smoke))  # us/block
    loop_sum, smoke_sum = sum(loop_cpu.values()), sum(smoke_cpu.values())
    predicted = smoke_wall / smoke_per_block * loop_per_block + (loop_sum - smoke_sum)

    def nodes(cpu: dict[str, float]) -> str:
        return ', '.join(f'{name} {us:.0f}' for name, us in
                         sorted(cpu.items(), key=lambda item: -item[1]) if us >= 0.5)

    return row(f'{tag}_callback_cpu_per_block', loop_sum, 'us/block', smoke_sum,
               'smoke loop, same graph mode',
               note=f'CPU inside the subscription callbacks, us/block (a short run): '
                    f'{nodes(loop_cpu)}; smoke: {nodes(smoke_cpu)}. Wall per block '
                    f'{loop_wall:.0f} us, predicted {predicted:.0f} us from the smoke loop\'s '
                    f'{smoke_wall:.0f} us (its cost per delivery x the loop\'s deliveries + '
                    f'the extra callback CPU)')
