"""
What the stack scenarios share: the bench at the DSP's 20 kHz, setpoint steps, the estimator,
the sliding-mode controllers of Fig. 8 and the figures beside the bag (no rclpy here).
"""

from __future__ import annotations

from pathlib import Path
import sys

from de_bringup.analysis import stack as sa
from de_bringup.analysis import stack_figures as sf
from de_bringup.graph.spec import NodeSpec

FS = 20000.0  # Hz, f_DSP (Section 5.1)
ENERGY, VOLTAGE, STRAIN, FORCE = 4, 2, 1, 3  # Setpoint.quantity
BLOCKED = {'mechanics': 'blocked', 'blocked_strain': 0.0}  # the paper's blocked rig
CONTROLLERS = {
    '2pc8': {'law': 'two_point', 'adaptive': False, 'peak_current': 8.0},
    '2pc4': {'law': 'two_point', 'adaptive': False, 'peak_current': 4.0},
    '3pc': {'law': 'three_point', 'adaptive': True, 'peak_current': 8.0,
            'peak_current_min': 4.0},
}


def stack_bench(block_size: int, **extra) -> NodeSpec:
    """The bench: the stack on the flyback at f_DSP, seed 0, ``block_size`` samples a block."""
    return NodeSpec('bench', {'transducer': 'stack', 'power_stage': 'flyback',
                              'sample_rate': FS, 'block_size': block_size, 'seed': 0,
                              'lockstep_timeout': 5.0, **extra})


def setpoint_steps(quantity: int, times: list[float], values: list[float], block_size: int,
                   lead_blocks: int = 4) -> NodeSpec:
    """``setpoint_waveform`` stepping ``quantity`` to ``values`` at ``times`` (s), ahead."""
    period = block_size / FS
    return NodeSpec('setpoint_waveform', {
        'quantity': quantity, 'shape': 'steps', 'step_times': [float(t) for t in times],
        'step_values': [float(v) for v in values], 'initial': float(values[0]),
        'period': period, 'lead': lead_blocks * period})


def figure(bag: Path, name: str, plot, run: sa.StackRun, title: str, *panels) -> None:
    """``plot(run, BAG/NAME.png, title, *panels)``: a failed figure is said on stderr."""
    try:
        plot(run, bag / f'{name}.png', title, *panels)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


def figure_bandwidth(bag: Path, name: str, freqs, gains, title: str, **kwargs) -> None:
    """The Fig. 9 Bode plot as BAG/NAME.png: a failed figure is said on stderr."""
    try:
        sf.plot_bandwidth(freqs, gains, bag / f'{name}.png', title, **kwargs)
    except Exception as err:  # noqa: BLE001 - a figure must never cost the metrics
        print(f'{name}: figure not written ({type(err).__name__}: {err})', file=sys.stderr)


def estimator_node(feedback: str, **extra) -> NodeSpec:
    """``ekf_estimator``: self-sensing (``ekf``) or the sensor-based filter (``sensor``)."""
    return NodeSpec('ekf_estimator',
                    {**({'feedback': 'sensor'} if feedback == 'sensor' else {}), **extra})


def kind(feedback: str) -> str:
    return 'sensor-based' if feedback == 'sensor' else 'self-sensing'


def feedforward_result(bag: Path, name: str, run: sa.StackRun, metrics: dict[str, float],
                       title: str, panels: tuple[str, ...]) -> dict[str, float]:
    """``metrics`` plus the unanswered blocks, after the Fig. 10-14 figure is written."""
    metrics['blocks_unanswered'] = sa.blocks_unanswered(run)
    figure(bag, name, sf.plot_feedforward, run, title, panels)
    return metrics
