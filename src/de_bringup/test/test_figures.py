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
    before = set(pyplot().get_fignums())  # another test's figures may still be open
    out = sf.plot_energy_control(_stack_run(), tmp_path / 'fig8.png', 'Fig. 8', (0.05, 0.06),
                                 0.05)
    assert out.read_bytes()[:4] == b'\x89PNG'
    assert set(pyplot().get_fignums()) <= before  # it closed its own


def _tube_run(closed_loop=True, self_sensing=True, blocks=1600, rate=32.0):
    """
    50 s of a tube run at 32 blocks/s, from rest: the laser follows a 0.3 +- 0.05 mm reference
    with a 2 s lag at the start; samples of 1024 Hz with a 32 Hz probe.
    """
    from de_bringup.analysis.tube import TubeRun

    rng = np.random.default_rng(1)
    t = (np.arange(blocks) + 1) / rate
    reference = 3e-4 + 5e-5 * np.sin(2 * np.pi * 0.05 * t)
    laser = reference * (1.0 - np.exp(-t / 2.0)) + rng.normal(0.0, 2e-6, blocks)
    self_sensed = laser + rng.normal(0.0, 3e-6, blocks)
    c = 617e-12 + 3e-8 * laser
    n = blocks * 32
    ts = np.arange(n) / 1024.0
    command = 1000.0 + 1e6 * reference
    samples = {'t': ts, 'index': np.arange(n),
               'voltage': np.repeat(command, 32) + 100.0 * np.sin(2 * np.pi * 32.0 * ts),
               'current': 1.2e-5 * np.cos(2 * np.pi * 32.0 * ts)}
    run = TubeRun(t=t, index=np.arange(blocks) * 32 + 31, laser=laser, true_capacitance=c,
                  self_sensed=self_sensed if self_sensing else np.full(blocks, math.nan),
                  capacitance=c, reference=reference if closed_loop else np.full(blocks,
                                                                                 math.nan),
                  command=command)
    return run, samples


def _over_time(fig):
    """The panels over the run's time (those sharing the first one's x axis)."""
    first = fig.axes[0]
    return [ax for ax in fig.axes if first.get_shared_x_axes().joined(first, ax)]


def test_signals_show_the_reference_on_top_the_zoom_beside_the_data_and_the_whole_error():
    from de_bringup.analysis.tube import draw_tube_run

    run, samples = _tube_run()
    fig = draw_tube_run(run, 'closed loop', closed_loop=True, samples=samples, skip=10.0)
    try:
        fig.canvas.draw()
        panels = _over_time(fig)
        assert [ax.get_ylabel().split('\n')[0] for ax in panels] == [
            'voltage / kV', 'current / \u00b5A', 'capacitance / pF', 'displacement / mm',
            'error / \u00b5m']
        lines = {line.get_label(): line for line in panels[3].get_lines()}
        reference, laser = lines['reference'], lines['laser']
        assert reference.get_zorder() > laser.get_zorder() > lines['self-sensed'].get_zorder()
        assert reference.get_color() != laser.get_color()
        assert reference.get_linestyle() != laser.get_linestyle()
        # the sample zooms are panels of their own: none lies over a panel of the run
        zooms = [ax for ax in fig.axes if ax not in panels]
        assert [ax.get_ylabel() for ax in zooms] == ['voltage / kV', 'current / \u00b5A']
        for zoom in zooms:
            assert zoom.get_xlim()[1] - zoom.get_xlim()[0] < 0.5
            for ax in panels:
                assert not zoom.get_position().overlaps(ax.get_position())
        # each legend above its panel, not over its data
        renderer = fig.canvas.get_renderer()
        for ax in panels:
            assert ax.get_legend() is not None, ax.get_ylabel()
            legend_box = ax.get_legend().get_window_extent(renderer)
            assert legend_box.y0 >= ax.get_window_extent(renderer).y1 - 1.0, ax.get_ylabel()
        # the start from rest (300 um off) on the error axis, the settled error not dwarfed
        err = panels[4]
        tracking = (run.reference - run.laser) * 1e6
        low, high = err.get_ylim()
        assert high >= np.max(np.abs(tracking)) and low <= -np.max(np.abs(tracking))
        assert err.get_yscale() == 'symlog'
        assert err.get_yscale() == 'symlog' and err.yaxis.get_transform().linthresh < 60.0
        # the part the numbers leave out is marked
        assert any('left out of the numbers (first 10 s)' in text for text in _legend(err))
    finally:
        pyplot().close(fig)


def test_a_small_error_stays_on_a_linear_axis():
    from de_bringup.analysis.tube import draw_tube_run

    run, samples = _tube_run(closed_loop=False)
    run = run.__class__(**{**run.__dict__, 'laser': run.self_sensed + 1e-6})  # no start
    fig = draw_tube_run(run, 'open loop', closed_loop=False, samples=samples)
    try:
        err = _over_time(fig)[-1]
        assert err.get_ylabel() == 'error / \u00b5m' and err.get_yscale() == 'linear'
        assert _legend(err) == ['laser - self-sensed (self-sensing)']
        assert 'reference' not in _legend(_over_time(fig)[3])
    finally:
        pyplot().close(fig)


def test_a_calibration_run_has_no_empty_panel(tmp_path):
    from de_bringup.analysis.tube import draw_tube_run
    from de_bringup.analysis.tube import plot_tube_run

    # before a calibration nothing is self-sensed: no error to show, no self-sensed trace
    run, samples = _tube_run(closed_loop=False, self_sensing=False)
    fig = draw_tube_run(run, 'calibration', closed_loop=False, samples=samples, skip=20.0)
    try:
        panels = _over_time(fig)
        assert [ax.get_ylabel() for ax in panels] == [
            'voltage / kV', 'current / \u00b5A', 'capacitance / pF', 'displacement / mm']
        for ax in fig.axes:
            shown = [line for line in ax.get_lines()
                     if np.isfinite(np.asarray(line.get_ydata(), dtype=float)).any()]
            assert shown or ax.collections, f'{ax.get_ylabel()}: an empty panel'
        assert _legend(panels[3]) == ['laser', 'left out of the numbers (first 20 s)']
    finally:
        pyplot().close(fig)
    before = set(pyplot().get_fignums())  # another test's figures may still be open
    out = plot_tube_run(run, tmp_path / 'calibration.png', 'calibration', closed_loop=False,
                        samples=samples, skip=20.0)
    assert out.read_bytes()[:4] == b'\x89PNG' and set(pyplot().get_fignums()) <= before
