"""
Checks of the lockstep smoke run, from its bag alone (no rclpy here).

The smoke run drives the series-RC load (``de_hw_sim.rc_load``) with a constant voltage V,
applied from block 1 (one block of latency): the current is 0 in block 0 and from ``t_1 = n /
fs`` ``i(t) = V / R exp(-(t - t_1) / (R C))``, which the samples must match to 1e-9 relative.
"""

from __future__ import annotations

from pathlib import Path

from de_node_common.codes import SAFE_LAST_INDEX
import numpy as np

from de_rosbag.opening import closing_bag

CURRENT_TOLERANCE = 1e-9  # relative


def block_indices(path: Path | str, topic: str, field: str) -> np.ndarray:
    """The index field of every message on ``topic``, in recording order."""
    with closing_bag(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return np.array([getattr(reader.deserialize(raw, c.msgtype), field)
                         for c, _, raw in reader.messages(connections=conns)], dtype=np.int64)


def check_blocks(indices: np.ndarray, expected: np.ndarray) -> dict[str, float]:
    """Count missing, repeated and out-of-order blocks against the expected indices."""
    unique = set(indices.tolist())
    return {
        'missing': float(len(set(expected.tolist()) - unique)),
        'repeated': float(len(indices) - len(unique)),
        'out_of_order': float(np.count_nonzero(np.diff(indices) <= 0)),
    }


def evaluate_smoke(path: Path | str, *, block_size: int, sample_rate: float, duration: float,
                   voltage: float, resistance: float, capacitance: float) -> dict[str, float]:
    """Blocks expected, per-topic block faults and ``max_rel_current_error`` of a smoke bag."""
    from de_bringup.analysis.series import read_series

    n_blocks = int(np.ceil(duration * sample_rate / block_size - 1e-9))
    firsts = np.arange(n_blocks) * block_size
    lasts = firsts + block_size - 1
    metrics: dict[str, float] = {'blocks_expected': float(n_blocks)}
    for topic, field, expected in (('/voltage', 'first_index', firsts),
                                   ('/current', 'first_index', firsts),
                                   ('/truth', 'last_index', lasts),
                                   ('/command', 'last_index', lasts)):
        got = block_indices(path, topic, field)
        if topic == '/command':  # the controller's last, safe command answers no block
            got = got[got != SAFE_LAST_INDEX]
        faults = check_blocks(got, expected)
        name = topic.strip('/')
        metrics[f'{name}_blocks'] = float(len(got))
        metrics[f'{name}_faults'] = sum(faults.values())
    current = read_series(path, 'current', ['index', 'data'])
    index = current['index'].astype(np.int64)
    t = index / sample_rate
    t_step = block_size / sample_rate
    tau = resistance * capacitance
    expected_current = np.where(
        t >= t_step, voltage / resistance * np.exp(-(t - t_step) / tau), 0.0)
    scale = np.where(expected_current != 0.0, np.abs(expected_current), voltage / resistance)
    rel = np.abs(current['data'] - expected_current) / scale
    metrics['samples'] = float(len(index))
    metrics['max_rel_current_error'] = float(rel.max()) if len(rel) else float('inf')
    return metrics
