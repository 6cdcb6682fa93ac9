"""
Figures of the stack runs in the layout of the paper's (PNG, matplotlib's Agg backend): energy
control (Fig. 8), feed-forward (Fig. 10-14), estimation (Fig. 6-7), bandwidth (Fig. 9).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from de_bringup.analysis.plotting import pyplot
from de_bringup.analysis.plotting import save
from de_bringup.analysis.stack import cutoff_frequency
from de_bringup.analysis.stack import energy_spread
from de_bringup.analysis.stack import setpoint_at
from de_bringup.analysis.stack import StackRun


def plot_energy_control(run: StackRun, path: Path, title: str,
                        window: tuple[float, float] = (0.05, 0.06),
                        paper_std: float | None = None) -> Path:
    """Fig. 8 as :func:`draw_energy_control` draws it, written to ``path`` (PNG)."""
    return save(draw_energy_control(run, title, window, paper_std), path, dpi=120)


def draw_energy_control(run: StackRun, title: str, window: tuple[float, float] = (0.05, 0.06),
                        paper_std: float | None = None):
    """
    Fig. 8 layout: energy with its setpoint, power state and peak current, strain, the spread
    ``window`` (s) shaded; below, U - U* over the window with our std and the paper's
    ``paper_std`` (mJ, Section 5.3; None: the paper gives none) about its mean. The figure.
    """
    plt = pyplot()
    fig = plt.figure(figsize=(7.0, 8.5), layout='constrained')
    outer = fig.add_gridspec(2, 1, height_ratios=(2.8, 1.0))
    run_rows = outer[0].subgridspec(3, 1, height_ratios=(1.0, 1.0, 0.8))
    axes = [fig.add_subplot(run_rows[0])]
    axes += [fig.add_subplot(run_rows[k], sharex=axes[0]) for k in (1, 2)]
    ms = 1e3
    tr, es, cm = run.truth, run.estimate, run.command
    ax = axes[0]
    ax.plot(tr['t'] * ms, tr['energy'] * ms, label='true (sensor-based view)', lw=1.0)
    if es['t'].size:
        ax.plot(es['t'] * ms, es['energy'] * ms, label='estimate fed back', lw=0.8, alpha=0.8)
    target = setpoint_at(run, tr['t'])
    energy_setpoint = run.setpoint['t'].size and np.all(run.setpoint['quantity'] == 4)
    if energy_setpoint:
        ax.step(tr['t'] * ms, target * ms, where='post', label='setpoint U*', color='k', lw=0.8)
    ax.set_ylabel('U_c,diel / mJ')
    t0, t1 = window[0] * ms, window[1] * ms
    for a in axes:
        a.axvspan(t0, t1, color='0.85', lw=0, zorder=0)
    ax.plot([], [], color='0.85', lw=6, label=f'spread window {t0:g}-{t1:g} ms')
    ax.legend(fontsize=7, loc='lower right')
    _power_panel(axes[1], cm)
    ax = axes[2]
    ax.plot(tr['t'] * ms, tr['strain'] * 100, label='laser', lw=1.0)
    if es['t'].size:
        ax.plot(es['t'] * ms, es['strain'] * 100, label='estimate', lw=0.8, alpha=0.8)
    ax.set_ylabel('strain / %')
    ax.set_xlabel('t / ms')
    ax.legend(fontsize=7, loc='lower right')
    for a in axes[:2]:
        a.tick_params(labelbottom=False)
    _spread_panel(fig.add_subplot(outer[1]), run, window, paper_std,
                  target if energy_setpoint else None)
    fig.suptitle(title, fontsize=9)
    return fig


def _power_panel(ax, cm: dict[str, np.ndarray]) -> None:
    """The commanded power state and, on a twin axis, the peak current, with their legend."""
    ms = 1e3
    power = ax.step(cm['t'] * ms, cm['power'], where='post', lw=0.6,
                    label='power state p / p_max (left)')
    ax.set_ylabel('p / p_max')
    ax.set_ylim(-1.2, 2.2)  # room above +1 for the peak current and the legend
    ax.set_yticks([-1, 0, 1])
    ax2 = ax.twinx()
    current = ax2.step(cm['t'] * ms, cm['peak_current'], where='post', color='tab:red', lw=1.0,
                       label='peak current I_m,max (right)')
    top = float(np.nanmax(cm['peak_current'])) if cm['t'].size else math.nan
    ax2.set_ylim(0.0, top / 0.75 if top > 0 else 1.0)  # its largest above p = +1
    ax2.set_ylabel('I_m,max / A', color='tab:red')
    ax.legend(handles=power + current, fontsize=7, loc='upper center', ncol=2)


def _spread_panel(ax, run: StackRun, window: tuple[float, float], paper_std: float | None,
                  target: np.ndarray | None) -> None:
    """U - U* (U - its mean without an energy setpoint) over ``window``, mean +- std bands."""
    ms = 1e3
    tr = run.truth
    w = (tr['t'] >= window[0] - 1e-12) & (tr['t'] <= window[1] + 1e-12)
    if not np.any(w):
        ax.set_axis_off()
        return
    spread = energy_spread(run, *window)
    ours, mean = spread['energy_std'], spread['energy_mean_error']
    reference = target[w] if target is not None else np.full(int(w.sum()), np.mean(
        tr['energy'][w]))
    if target is None:
        mean = 0.0
    ax.plot(tr['t'][w] * ms, (tr['energy'][w] - reference) * ms, lw=1.0, label='true')
    ax.axhspan(mean - ours, mean + ours, color='C0', alpha=0.15, lw=0,
               label=f'mean \u00b1 std, ours: {ours:.3g} mJ')
    if paper_std is not None:
        for sign in (-1.0, 1.0):
            ax.axhline(mean + sign * paper_std, color='C2', lw=1.2, ls='--',
                       label=f'mean \u00b1 std, paper: {paper_std:g} mJ' if sign > 0 else None)
    ax.axhline(mean, color='k', lw=0.5)
    what = 'U - U*' if target is not None else 'U - mean'
    paper = (f'paper {paper_std:g} mJ (Section 5.3)' if paper_std is not None
             else 'the paper gives no value for this controller')
    ax.set_title(f'{what} over {window[0] * ms:g}-{window[1] * ms:g} ms: std ours '
                 f'{ours:.3g} mJ, {paper}', fontsize=8)
    ax.set_ylabel(f'{what} / mJ')
    ax.set_xlabel('t / ms')
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.4 * (hi - lo))  # the legend above the data
    ax.legend(fontsize=7, loc='upper center', ncol=3)


def plot_feedforward(run: StackRun, path: Path, title: str,
                     panels: tuple[str, ...]) -> Path:
    """
    Fig. 10-14 layout (PNG): the ``panels`` over time (``voltage``, ``strain``, ``force``,
    ``energy``: truth, estimate, the setpoint of that quantity), then the power state.
    """
    plt = pyplot()
    fig, axes = plt.subplots(len(panels) + 1, 1, sharex=True,
                             figsize=(7.0, 2.0 * (len(panels) + 1)))
    ms = 1e3
    tr, es, cm = run.truth, run.estimate, run.command
    quantity = int(run.setpoint['quantity'][0]) if run.setpoint['t'].size else -1
    target = setpoint_at(run, tr['t'])
    spec = {  # panel: (truth field, estimate field, scale, label, setpoint quantity)
        'voltage': ('voltage_p', None, 1e-3, 'v_p / kV', 2),
        'strain': ('strain', 'strain', 100.0, 'strain / %', 1),
        'force': ('force', 'load_force', 1.0, 'F / N', 3),
        'energy': ('energy', 'energy', 1e3, 'U_c,diel / mJ', 4),
    }
    for ax, name in zip(axes, panels):
        field, est_field, scale, label, q = spec[name]
        ax.plot(tr['t'] * ms, tr[field] * scale, lw=1.0,
                label='load cell' if name == 'force' else 'laser' if name == 'strain'
                else 'true')
        if est_field and es['t'].size:
            ax.plot(es['t'] * ms, es[est_field] * scale, lw=0.8, alpha=0.8, label='estimate')
        if quantity == q:
            ax.step(tr['t'] * ms, target * scale, where='post', color='k', lw=0.8,
                    label='setpoint')
        ax.set_ylabel(label)
        ax.legend(fontsize=7, loc='lower right')
    ax = axes[-1]
    _power_panel(ax, cm)
    ax.set_xlabel('t / ms')
    fig.suptitle(title, fontsize=9)
    return save(fig, path, dpi=120)


def plot_estimation(run: StackRun, path: Path, title: str) -> Path:
    """Fig. 6-7 layout (PNG): charge, energy, strain and load force, truth against the EKF."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(9.0, 5.5))
    tr, es = run.truth, run.estimate
    axes[0, 0].plot(tr['t'], tr['charge'] * 1e6, label='true')
    axes[0, 0].plot(es['t'], es['charge'] * 1e6, label='stack Eq. (10)', lw=0.8)
    axes[0, 0].set_ylabel('q_p / \u00b5C')
    axes[0, 0].legend(fontsize=7)
    axes[1, 0].plot(tr['t'], tr['energy'] * 1e3, label='true')
    axes[1, 0].plot(es['t'], es['energy'] * 1e3, label='estimate', lw=0.8)
    axes[1, 0].set_ylabel('U_c,diel / mJ')
    axes[1, 0].set_xlabel('t / s')
    axes[0, 1].plot(tr['t'], tr['strain'] * 100, label='laser')
    axes[0, 1].plot(es['t'], es['strain'] * 100, label='self-sensing EKF', lw=0.8)
    axes[0, 1].set_ylabel('strain / %')
    axes[0, 1].legend(fontsize=7)
    axes[1, 1].plot(tr['t'], tr['force'], label='load cell')
    axes[1, 1].plot(es['t'], es['load_force'], label='EKF', lw=0.8)
    axes[1, 1].set_ylabel('F_load / N')
    axes[1, 1].set_xlabel('t / s')
    axes[1, 1].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    return save(fig, path, dpi=120)


def plot_bandwidth(freqs: np.ndarray, gains: np.ndarray, path: Path, title: str, *,
                   phases: np.ndarray | None = None, paper_cutoff: float | None = None) -> Path:
    """Fig. 9 layout (PNG): gain and phase over log f, -3 dB, ours and the paper's cut-off."""
    plt = pyplot()
    rows = 2 if phases is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(6.0, 2.2 + 1.8 * rows), sharex=True,
                             squeeze=False)
    ax = axes[0, 0]
    ax.semilogx(freqs, gains, 'o-', ms=3, label='ours')
    ax.axhline(-3.0, color='k', lw=0.6, ls='--', label='-3 dB')
    cutoff = cutoff_frequency(freqs, gains)
    if math.isfinite(cutoff):
        ax.plot([cutoff], [-3.0], 'rv', ms=7, label=f'our -3 dB point: {cutoff:.0f} Hz')
    if paper_cutoff is not None:
        for a in axes[:, 0]:
            a.axvline(paper_cutoff, color='C2', lw=1.0, ls=':')
        ax.plot([], [], color='C2', lw=1.0, ls=':', label=f'paper: ~{paper_cutoff:g} Hz')
    ax.set_ylabel('|U / U*| / dB')
    ax.legend(fontsize=7, loc='lower left')
    if phases is not None:
        axes[1, 0].semilogx(freqs, phases, 'o-', ms=3, color='C1')
        axes[1, 0].set_ylabel('phase / deg')
    axes[-1, 0].set_xlabel('f / Hz')
    from matplotlib.ticker import NullFormatter
    from matplotlib.ticker import ScalarFormatter
    for a in axes[:, 0]:
        a.grid(True, which='both', lw=0.3)
        a.xaxis.set_major_formatter(ScalarFormatter())  # 100, 1000: not 10^2, 10^3
        a.xaxis.set_minor_formatter(NullFormatter())
    ax.set_title(title, fontsize=9)
    return save(fig, path, dpi=120)
