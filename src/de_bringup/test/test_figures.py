"""
The scenarios' figures as a reader sees them, drawn from synthetic runs: Fig. 8's legends, its
spread window and the paper's value; the tube's signals with the reference on top, the sample
zooms beside the data, the start of the error in view, no empty panel.
"""

import math

import numpy as np
import pytest

from de_bringup.analysis import stack as sa
from de_bringup.analysis import stack_figures as sf
from de_bringup.analysis.plotting import pyplot


def _stack_run(n=600, dt=1e-4):
    """60 ms of a stack run: energy steps 6.75 / 18.75 / 12 mJ with a 0.2 mJ ripple."""
    t = np.arange(n) * dt
    setpoint = {'t': np.array([0.0, 0.02, 0.04]), 'quantity': np.full(3, 4),
                'value': np.array([6.75e-3, 18.75e-3, 12e-3])}
    target = np.select([t >= 0.04, t >= 0.02], [12e-3, 18.75e-3], 6.75e-3)
    energy = target + 2e-4 * np.sin(2 * np.pi * 2000.0 * t)
    zeros = np.zeros(n)
    truth = {'t': t, 'energy': energy, 'strain': zeros, 'force': zeros, 'voltage_p': zeros,
             'charge': zeros}
    estimate = {'t': t, 'energy': energy + 1e-5, 'strain': zeros, 'load_force': zeros,
                'charge': zeros}
    command = {'t': t, 'power': np.sign(np.sin(2 * np.pi * 2000.0 * t)),
               'peak_current': np.full(n, 8.0), 'mode': zeros, 'voltage': zeros}
    return sa.StackRun(truth=truth, estimate=estimate, command=command, setpoint=setpoint)


def _legend(ax):
    legend = ax.get_legend()
    return [] if legend is None else [t.get_text() for t in legend.get_texts()]


@pytest.mark.parametrize('paper_std', [0.05, None])
def test_fig8_names_its_panels_marks_the_window_and_gives_the_papers_spread(paper_std):
    run = _stack_run()
    fig = sf.draw_energy_control(run, 'Fig. 8', (0.05, 0.06), paper_std)
    try:
        energy, power, strain, twin, spread = (fig.axes[0], fig.axes[1], fig.axes[2],
                                               fig.axes[3], fig.axes[4])
        assert 'spread window 50-60 ms' in _legend(energy)
        # the power panel says what its two traces are, the twin axis's included
        assert _legend(power) == ['power state p / p_max (left)',
                                  'peak current I_m,max (right)']
        assert twin.get_ylabel() == 'I_m,max / A' and power.get_ylabel() == 'p / p_max'
        for ax in (energy, power, strain):  # the window shaded on every panel over time
            spans = [p.get_x() for p in ax.patches]
            assert any(x == pytest.approx(50.0) for x in spans), ax.get_ylabel()
        ours = sa.energy_spread(run, 0.05, 0.06)['energy_std']
        assert ours == pytest.approx(0.2e3 / math.sqrt(2) * 1e-3, rel=0.05)  # the ripple's
        title = spread.get_title()
        assert f'std ours {ours:.3g} mJ' in title
        assert spread.get_xlim()[0] > 49.0 and spread.get_xlim()[1] < 61.0  # the window only
        if paper_std is None:
            assert 'the paper gives no value' in title
            assert not any('paper' in text for text in _legend(spread))
        else:
            assert 'paper 0.05 mJ (Section 5.3)' in title
            assert 'mean \u00b1 std, paper: 0.05 mJ' in _legend(spread)
            assert f'mean \u00b1 std, ours: {ours:.3g} mJ' in _legend(spread)
    finally:
        pyplot().close(fig)


def test_fig8_is_written(tmp_path):
    out = sf.plot_energy_control(_stack_run(), tmp_path / 'fig8.png', 'Fig. 8', (0.05, 0.06),
                                 0.05)
    assert out.read_bytes()[:4] == b'\x89PNG'
    assert not pyplot().get_fignums()
