"""
The tube paper's numbers from a bag (no rclpy here): error tables, calibration fit, figures.

Series aligned by ``last_index``. Table II (open loop): ``RMS(z_laser - z_self) / ptp(z_laser)``;
Table III, tube Eq. 12 (closed loop): ``RMS(r - z_laser) / ptp(r)``, ``r`` the setpoint in force at
each block's last sample; in %, after ``skip`` s, the laser's noise included. Calibration (Sec.
III-C, Fig. 6): the cubic z = f(C) and the static feed-forward V(z).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial

from de_bringup.analysis.plotting import grid
from de_bringup.analysis.plotting import pyplot
from de_bringup.analysis.plotting import save
from de_rosbag.reader import read_topics
from de_rosbag.typestore import BagError
from de_self_sensing.dynamic_sensing_model import DynamicSensingModel
from de_self_sensing.dynamic_sensing_model import fit_dynamic_model
from de_self_sensing.sensing_model import CubicSensingModel


@dataclasses.dataclass(frozen=True)
class TubeRun:
    """
    Per-block series of one run, aligned by the block's last sample: ``t`` (s), ``index`` (its last
    stream index), ``laser`` (m), ``true_capacitance`` (F), ``self_sensed`` (m, NaN: none),
    ``capacitance`` (self-sensed, F), ``reference`` (the setpoint in force, its unit; NaN before
    the first), ``command`` (answering this block, applied during the next one, V).
    """

    t: np.ndarray
    index: np.ndarray
    laser: np.ndarray
    true_capacitance: np.ndarray
    self_sensed: np.ndarray
    capacitance: np.ndarray
    reference: np.ndarray
    command: np.ndarray

    def after(self, skip: float) -> np.ndarray:
        """Mask of the blocks after ``skip`` seconds."""
        return self.t > skip


def _by_index(index: np.ndarray, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """values[k] where keys[k] == index, NaN where the index has no value."""
    out = np.full(index.shape, math.nan)
    if keys.size == 0:
        return out
    order = np.argsort(keys, kind='stable')
    keys, values = keys[order], values[order]
    pos = np.clip(np.searchsorted(keys, index), 0, keys.size - 1)
    hit = keys[pos] == index
    out[hit] = values[pos[hit]]
    return out


TUBE_TOPICS = {  # topic: fields of a tube run
    '/truth': ['last_index', 'displacement', 'capacitance'],
    '/strain': ['last_index', 'displacement'],
    '/capacitance': ['last_index', 'capacitance'],
    '/command': ['last_index', 'voltage'],
    '/setpoint': ['value'],
}


def load_tube_run(path: Path | str) -> TubeRun:
    """A tube run's bag in one pass (BagError: no ``truth``: not a bench run)."""
    return tube_run(read_topics(path, TUBE_TOPICS, optional=TUBE_TOPICS, as_run=True), path)


def tube_run(read: dict[str, dict[str, np.ndarray]], path: Path | str) -> TubeRun:
    """The run from ``TUBE_TOPICS`` series read with others (BagError: no ``truth``)."""
    truth = read['/truth']
    if truth['t'].size == 0:
        raise BagError(f'{path}: no truth messages: not a bench run')
    index = truth['last_index'].astype(np.int64)

    def aligned(topic: str, field: str) -> np.ndarray:
        s = read[topic]
        return _by_index(index, s['last_index'].astype(np.int64), s[field])

    reference = np.full(index.shape, math.nan)
    sp = read['/setpoint']
    if sp['t'].size:
        order = np.argsort(sp['t'], kind='stable')
        st, sv = sp['t'][order], sp['value'][order]
        pos = np.searchsorted(st, truth['t'] + 1e-12, side='right') - 1
        reference = np.where(pos >= 0, sv[np.clip(pos, 0, None)], math.nan)
    return TubeRun(t=truth['t'], index=index, laser=truth['displacement'],
                   true_capacitance=truth['capacitance'],
                   self_sensed=aligned('/strain', 'displacement'),
                   capacitance=aligned('/capacitance', 'capacitance'),
                   reference=reference, command=aligned('/command', 'voltage'))


def error_percent(reference: np.ndarray, actual: np.ndarray) -> float:
    """RMS(reference - actual) / peak-to-peak(reference) x 100 (the papers' error measure)."""
    ok = np.isfinite(reference) & np.isfinite(actual)
    if ok.sum() < 2 or np.ptp(reference[ok]) <= 0.0:
        return math.nan
    e = reference[ok] - actual[ok]
    return float(np.sqrt(np.mean(e * e)) / np.ptp(reference[ok]) * 100.0)


def paper_reading_percent(laser: np.ndarray, other: np.ndarray) -> float:
    """|RMS(laser) - RMS(other)| / RMS(laser) x 100, %: the paper's sentence read literally."""
    ok = np.isfinite(laser) & np.isfinite(other)
    if ok.sum() < 2:
        return math.nan
    rms_laser = float(np.sqrt(np.mean(laser[ok] ** 2)))
    if rms_laser <= 0.0:
        return math.nan
    rms_other = float(np.sqrt(np.mean(other[ok] ** 2)))
    return abs(rms_laser - rms_other) / rms_laser * 100.0


def readings(run: TubeRun, skip: float, *, closed_loop: bool) -> dict[str, float]:
    """
    Every error reading after ``skip`` s, %: ``error_percent`` (over the range),
    ``paper_reading_percent`` and, closed loop, ``self_sensing_error_percent``.
    """
    m = run.after(skip)
    if not closed_loop:
        return {'error_percent': self_sensing_error(run, skip),
                'paper_reading_percent': paper_reading_percent(run.laser[m], run.self_sensed[m])}
    return {'error_percent': tracking_error(run, skip),
            'paper_reading_percent': paper_reading_percent(run.laser[m], run.reference[m]),
            'self_sensing_error_percent': self_sensing_error(run, skip)}


def self_sensing_error(run: TubeRun, skip: float) -> float:
    """Table II: laser against self-sensed displacement, %, after ``skip`` s."""
    m = run.after(skip)
    return error_percent(run.laser[m], run.self_sensed[m])


def tracking_error(run: TubeRun, skip: float) -> float:
    """Table III / tube Eq. 12: setpoint against laser displacement, %, after ``skip`` s."""
    m = run.after(skip)
    return error_percent(run.reference[m], run.laser[m])


@dataclasses.dataclass(frozen=True)
class Calibration:
    """
    A calibration's result: ``model`` z = f(C) (cubic, tube Eq. 10, or rate-aware),
    ``feed_forward`` V(z) coefficients (V, ascending powers of z in m), ``fit_error`` (RMS(z_laser
    - model) / ptp(z_laser), %), ``n_points`` blocks, ``scan`` (dynamic: time constants s and
    residual m of the grid, best first).
    """

    model: CubicSensingModel | DynamicSensingModel
    feed_forward: tuple[float, ...]
    fit_error: float
    n_points: int
    scan: tuple = ()

    @property
    def kind(self) -> str:
        """'cubic' or 'dynamic' (the ``fft_estimator`` parameter ``sensing_model``)."""
        return 'dynamic' if isinstance(self.model, DynamicSensingModel) else 'cubic'

    @property
    def polynomial(self) -> str:
        """The static curve in words: 'cubic' (tube Eq. 10), else 'degree-d polynomial'."""
        degree = len(self.static_model.coefficients) - 1
        return 'cubic' if degree == 3 else f'degree-{degree} polynomial'

    @property
    def static_model(self) -> CubicSensingModel:
        """The cubic (for a dynamic model: its steady-state curve)."""
        return self.model.static if isinstance(self.model, DynamicSensingModel) else self.model

    def parameters(self) -> dict[str, dict]:
        """Parameters per node: ``fft_estimator`` (model_*), ``pi_controller`` (feed_forward)."""
        m = self.model.to_dict()
        return {'fft_estimator': {'sensing_model': self.kind,
                                  **{f'model_{k}': v for k, v in m.items()}},
                'pi_controller': {'feed_forward': [float(c) for c in self.feed_forward]}}


def fit_calibration(run: TubeRun, skip: float, degree: int = 3,
                    length: float = 0.110, *, model: str = 'cubic',
                    sample_rate: float = 1024.0) -> Calibration:
    """
    Fit z = f(C) and V(z) to a calibration run after ``skip`` s (Sec. III-C): ``model`` 'cubic'
    (tube Eq. 10) or 'dynamic' (its low-passes over every estimate, time constants by the
    residual); ``sample_rate`` Hz. :raises BagError: too few estimates, or an unknown model.
    """
    if model not in ('cubic', 'dynamic'):
        raise BagError(f"sensing model must be 'cubic' or 'dynamic', got {model!r}")
    m = run.after(skip) & np.isfinite(run.capacitance) & np.isfinite(run.laser)
    if m.sum() <= 4 * degree:
        raise BagError(f'calibration needs more than {4 * degree} blocks with a capacitance '
                       f'estimate after {skip:g} s, the bag has {int(m.sum())}')
    if model == 'dynamic':
        return _fit_dynamic_calibration(run, skip, degree, length, sample_rate)
    model = CubicSensingModel.fit(run.capacitance[m], run.laser[m], degree, length=length)
    fit_err = error_percent(run.laser[m], model.displacement(run.capacitance[m]))
    return Calibration(model=model, feed_forward=_feed_forward(run, m, degree),
                       fit_error=fit_err, n_points=int(m.sum()))


def _feed_forward(run: TubeRun, mask: np.ndarray, degree: int) -> tuple[float, ...]:
    """Static V(z): the command in force during a block against the laser at its end."""
    # The command answering block k-1 is in force during block k.
    applied = np.concatenate([[math.nan], run.command[:-1]])
    ok = mask & np.isfinite(applied)
    return tuple(float(c) for c in Polynomial.fit(run.laser[ok], applied[ok], degree)
                 .convert().coef)


def _fit_dynamic_calibration(run: TubeRun, skip: float, degree: int, length: float,
                             sample_rate: float) -> Calibration:
    valid = np.isfinite(run.capacitance)
    fit = fit_dynamic_model(run.index[valid] / sample_rate, run.capacitance[valid],
                            run.laser[valid], fit_mask=run.after(skip)[valid], degree=degree,
                            length=length)
    m = run.after(skip) & valid & np.isfinite(run.laser)
    z = np.full(run.t.shape, math.nan)
    z[valid] = fit.model.displacement_series(run.index[valid] / sample_rate,
                                             run.capacitance[valid])
    return Calibration(model=fit.model, feed_forward=_feed_forward(run, m, degree),
                       fit_error=error_percent(run.laser[m], z[m]), n_points=int(m.sum()),
                       scan=fit.scan)


SAMPLE_TOPICS = {'/voltage': ['index', 'data'], '/current': ['data']}  # topic: fields


def terminal_samples(read: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Terminal samples: ``t`` s, ``index``, ``voltage`` V, ``current`` A."""
    v, i = read['/voltage'], read['/current']
    n = min(v['t'].size, i['t'].size)
    return {'t': v['t'][:n], 'index': v['index'][:n], 'voltage': v['data'][:n],
            'current': i['data'][:n]}


def load_samples(path: Path | str) -> dict[str, np.ndarray]:
    """The bag's :func:`terminal_samples` (one pass over it)."""
    return terminal_samples(read_topics(path, SAMPLE_TOPICS, as_run=True))


def load_tube_run_and_samples(path: Path | str) -> tuple[TubeRun, dict[str, np.ndarray]]:
    """:func:`load_tube_run` and :func:`load_samples` of one bag in one pass over it."""
    read = read_topics(path, {**TUBE_TOPICS, **SAMPLE_TOPICS}, optional=TUBE_TOPICS,
                       as_run=True)
    return tube_run(read, path), terminal_samples(read)


def _envelope(ax, t: np.ndarray, values: np.ndarray, scale: float, label: str) -> None:
    """A per-sample signal as per-block min-max band and mean."""
    n = 32
    k = (values.size // n) * n
    if k == 0:
        return
    blocks = values[:k].reshape(-1, n) * scale
    tb = t[:k].reshape(-1, n).mean(axis=1)
    ax.fill_between(tb, blocks.min(axis=1), blocks.max(axis=1), color='C0', alpha=0.3,
                    lw=0, label=f'{label}: min-max per block')
    ax.plot(tb, blocks.mean(axis=1), color='C0', lw=0.8, label=f'{label}: block mean')


def _zoom_window(t: np.ndarray, zoom: float) -> np.ndarray:
    """The samples of ``zoom`` s from the middle of the run (mask)."""
    if t.size < 3:
        return np.zeros(t.shape, dtype=bool)
    mid = t[0] + 0.5 * (t[-1] - t[0])
    return (t >= mid) & (t <= mid + zoom)


def _legend_above(ax) -> None:
    """The panel's legend in one row above it, clear of the data."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc='lower left', bbox_to_anchor=(0.0, 1.0), ncol=4,
                  fontsize=7, frameon=False, borderaxespad=0.1, handlelength=1.6)


def _error_axis(err, shown: list[np.ndarray], late: np.ndarray) -> None:
    """
    Linear within the run's usual error (1.3 x the 99.5th percentile after its first tenth)
    and, when the start from rest is more than 3 times that, logarithmic beyond it: the start
    in view without dwarfing the rest.
    """
    finite = [np.abs(e[np.isfinite(e)]) for e in shown]
    settled = np.concatenate([np.abs(e[late & np.isfinite(e)]) for e in shown])
    if not settled.size:
        return
    usual = 1.3 * float(np.percentile(settled, 99.5))
    peak = max(float(e.max()) for e in finite if e.size)
    if usual <= 0.0:
        return
    if peak <= 3.0 * usual:
        top = max(usual, 1.1 * peak)
        err.set_ylim(-top, top)
        return
    from matplotlib.ticker import FixedLocator
    from matplotlib.ticker import FormatStrFormatter
    from matplotlib.ticker import MaxNLocator
    from matplotlib.ticker import NullLocator

    err.set_yscale('symlog', linthresh=usual, linscale=3.0)
    err.set_ylim(-1.2 * peak, 1.2 * peak)
    linear = [v for v in MaxNLocator(4, steps=[1, 2, 5, 10]).tick_values(-usual, usual)
              if abs(v) <= usual]
    decades = [10.0 ** k for k in range(math.ceil(math.log10(usual * 1.5)),
                                        math.floor(math.log10(1.2 * peak)) + 1)]
    err.yaxis.set_major_locator(FixedLocator(sorted(linear + decades + [-d for d in decades])))
    err.yaxis.set_major_formatter(FormatStrFormatter('%g'))
    err.yaxis.set_minor_locator(NullLocator())
    err.set_ylabel(f'error / \u00b5m\n(linear within \u00b1{usual:.3g})')


def plot_tube_run(run: TubeRun, path: Path, title: str, *, closed_loop: bool,
                  samples: dict[str, np.ndarray] | None = None,
                  skip: float | None = None) -> Path:
    """The figure :func:`draw_tube_run` draws, written to ``path`` (PNG)."""
    return save(draw_tube_run(run, title, closed_loop=closed_loop, samples=samples, skip=skip),
                path, dpi=110)


def draw_tube_run(run: TubeRun, title: str, *, closed_loop: bool,
                  samples: dict[str, np.ndarray] | None = None, skip: float | None = None,
                  zoom: float = 0.25):
    """
    Voltage, current (``samples``: per-block band, and ``zoom`` s of samples in a row below),
    capacitance, displacement with the reference on top, and the errors over time (Figs. 5, 7,
    9); a series with no value and a panel with no series are left out; the first ``skip`` s
    (not evaluated) shaded. The figure.
    """
    import textwrap

    plt = pyplot()
    errors = ([('reference - laser (tracking)', run.reference - run.laser, 'C3')] if closed_loop
              else []) + [('laser - self-sensed (self-sensing)', run.laser - run.self_sensed,
                           'C1')]
    errors = [error for error in errors if np.isfinite(error[1]).any()]
    rows = ['voltage', 'current'] if samples is not None else ['voltage']
    rows += ['capacitance', 'displacement'] + (['error'] if errors else [])
    zoomed = samples is not None and _zoom_window(samples['t'], zoom).sum() > 2
    fig = plt.figure(figsize=(9, 2.0 * len(rows) + (1.9 if zoomed else 0.6)),
                     layout='constrained')
    outer = fig.add_gridspec(2 if zoomed else 1, 1,
                             height_ratios=(2.0 * len(rows), 1.6) if zoomed else None)
    over_time = outer[0].subgridspec(len(rows), 1)
    axes = {}
    for k, name in enumerate(rows):
        axes[name] = fig.add_subplot(over_time[k], sharex=axes.get('voltage'))
    ax = axes['voltage']
    if samples is not None:
        _envelope(ax, samples['t'], samples['voltage'], 1e-3, 'terminal (monitor)')
        _envelope(axes['current'], samples['t'], samples['current'], 1e6, 'monitor')
        axes['current'].set_ylabel('current / \u00b5A')
    ax.plot(run.t, run.command * 1e-3, lw=0.8, color='C1', label='command')
    ax.set_ylabel('voltage / kV')
    ax = axes['capacitance']
    ax.plot(run.t, run.true_capacitance * 1e12, lw=0.8, color='C0', label='true')
    if np.isfinite(run.capacitance).any():
        ax.plot(run.t, run.capacitance * 1e12, lw=0.6, color='C1', label='self-sensed')
    ax.set_ylabel('capacitance / pF')
    ax = axes['displacement']  # the self-sensed noise below, the reference on top
    if np.isfinite(run.self_sensed).any():
        ax.plot(run.t, run.self_sensed * 1e3, lw=0.6, color='C1', alpha=0.8,
                label='self-sensed', zorder=2)
    ax.plot(run.t, run.laser * 1e3, lw=0.9, color='C0', label='laser', zorder=2.5)
    if closed_loop and np.isfinite(run.reference).any():
        ax.plot(run.t, run.reference * 1e3, lw=1.1, color='k', ls=(0, (4, 2)),
                label='reference', zorder=3)
    ax.set_ylabel('displacement / mm')
    if errors:
        err = axes['error']
        for label, e, color in errors:  # the tracking error, the closed loop's, on top
            err.plot(run.t, e * 1e6, lw=0.6, color=color, label=label,
                     zorder=2.5 if color == 'C3' else 2)
        err.axhline(0.0, color='k', lw=0.5)
        err.set_ylabel('error / \u00b5m')
        late = (run.t > run.t[0] + 0.1 * (run.t[-1] - run.t[0]) if run.t.size
                else np.zeros(0, dtype=bool))
        _error_axis(err, [e * 1e6 for _, e, _ in errors], late)
    if skip is not None and skip > 0 and run.t.size:
        for name, ax in axes.items():
            ax.axvspan(run.t[0], run.t[0] + skip, color='0.9', lw=0, zorder=0,
                       label=f'left out of the numbers (first {skip:g} s)'
                       if name == rows[-1] else None)
    if zoomed:
        window = _zoom_window(samples['t'], zoom)
        t_zoom = samples['t'][window]
        row = outer[1].subgridspec(1, 2)
        for k, (key, scale, label) in enumerate((('voltage', 1e-3, 'voltage / kV'),
                                                 ('current', 1e6, 'current / \u00b5A'))):
            z = fig.add_subplot(row[k])
            z.plot(t_zoom, samples[key][window] * scale, lw=0.7, color='C0')
            z.set_ylabel(label)
            z.set_xlabel('time / s')
            z.set_title(f'{key}: {zoom:g} s of samples from {t_zoom[0]:.4g} s', fontsize=8)
            grid(z)
            axes[key].axvspan(t_zoom[0], t_zoom[-1], color='C1', alpha=0.5, lw=0,
                              label=f'the {zoom:g} s below' if key == 'voltage' else None)
    axes[rows[-1]].set_xlabel('time / s')
    for name, ax in axes.items():
        grid(ax)
        _legend_above(ax)
        if name != rows[-1]:
            ax.tick_params(labelbottom=False)
    fig.suptitle('\n'.join(textwrap.wrap(title, 100)), fontsize=9)
    return fig


def plot_calibration(run: TubeRun, calibration: Calibration, skip: float, path: Path) -> Path:
    """Laser displacement against self-sensed capacitance with the fitted cubic (Fig. 6)."""
    plt = pyplot()
    m = run.after(skip) & np.isfinite(run.capacitance)
    static = calibration.static_model
    c = np.linspace(*static.capacitance_range, 200)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(run.capacitance[m] * 1e12, run.laser[m] * 1e3, '.', ms=2, label='measured')
    if calibration.kind == 'dynamic':
        model = calibration.model
        valid = np.isfinite(run.capacitance)
        z = model.displacement_series(run.index[valid] / 1024.0, run.capacitance[valid])
        keep = run.after(skip)[valid]
        ax.plot(run.capacitance[valid][keep] * 1e12, z[keep] * 1e3, '.', ms=1.5, color='C1',
                label=f'rate-aware model ({calibration.fit_error:.2f} % RMS)')
        ax.plot(c * 1e12, static.displacement(c) * 1e3, 'k-', lw=1.2,
                label='its steady-state cubic, tau = ' + ', '.join(
                    f'{tau:.3g}' for tau in model.time_constants) + ' s')
    else:
        ax.plot(c * 1e12, static.displacement(c) * 1e3, 'k-', lw=1.2,
                label=f'cubic fit ({calibration.fit_error:.2f} % RMS)')
    ax.set_xlabel('self-sensed capacitance / pF')
    ax.set_ylabel('laser displacement / mm')
    grid(ax)
    ax.legend()
    return save(fig, path, dpi=110)
