"""
A sweep's results: one row per task (its parameter values, seed, status, attempts, every
metric, checks passed), written as CSV and Markdown, and a figure of each metric against the
first swept parameter, the mean over seeds with their min-max spread, one line per value of
the other parameters.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from de_bringup.sweep.grid import Swept
from de_bringup.sweep.grid import Task

MAX_PANELS = 12


def metric_names(rows: list[dict]) -> list[str]:
    names: dict[str, None] = {}
    for row in rows:
        names.update(dict.fromkeys(row.get('metrics', {})))
    return list(names)


def records(tasks: list[Task], rows: dict[str, dict]) -> tuple[list[str], list[list]]:
    """(header, one list per task in the sweep's order); a task without a row is 'missing'."""
    metrics = metric_names(list(rows.values()))
    labels = [label for label, _ in tasks[0].values] if tasks else []
    header = [*labels, 'seed', 'status', 'attempts', *metrics, 'checks_passed', 'reason']
    out = []
    for task in tasks:
        row = rows.get(task.key, {'status': 'missing', 'attempts': 0, 'metrics': {},
                                  'checks': {}, 'reason': 'not run (interrupted)'})
        checks = row.get('checks', {})
        out.append([*(v for _, v in task.values), '' if task.seed is None else task.seed,
                    row['status'], row.get('attempts', 0),
                    *(row['metrics'].get(m, '') for m in metrics),
                    f'{sum(bool(c) for c in checks.values())}/{len(checks)}' if checks else '',
                    row.get('reason', '')])
    return header, out


def _cell(value) -> str:
    if isinstance(value, float):
        return f'{value:.5g}'
    return str(value).replace('|', '\\|')


def write_tables(directory: Path, tasks: list[Task], rows: dict[str, dict],
                 title: str) -> tuple[Path, Path]:
    """``sweep.csv`` and ``sweep.md`` in ``directory``."""
    header, body = records(tasks, rows)
    csv_path, md_path = directory / 'sweep.csv', directory / 'sweep.md'
    with open(csv_path, 'w', newline='') as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(body)
    lines = [f'# {title}', '', '| ' + ' | '.join(header) + ' |',
             '| ' + ' | '.join('---' for _ in header) + ' |']
    lines += ['| ' + ' | '.join(_cell(v) for v in row) + ' |' for row in body]
    md_path.write_text('\n'.join(lines) + '\n')
    return csv_path, md_path


def plot(directory: Path, swept: list[Swept], tasks: list[Task], rows: dict[str, dict],
         title: str) -> Path | None:
    """``sweep.png``: each metric against the first swept parameter (module docstring)."""
    done = {t.key: rows[t.key] for t in tasks if rows.get(t.key, {}).get('status') == 'ok'}
    metrics = metric_names(list(done.values()))[:MAX_PANELS]
    if not swept or not metrics:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    first = swept[0]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in first.values)
    xs = list(first.values) if numeric else list(range(len(first.values)))
    cols = min(3, len(metrics))
    rows_n = math.ceil(len(metrics) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.2 * cols, 3.2 * rows_n), squeeze=False)
    groups = sorted({tuple(v for _, v in t.values[1:]) for t in tasks}, key=str)
    for ax, metric in zip(axes.flat, metrics):
        for group in groups:
            means, lows, highs, at = [], [], [], []
            for x, value in zip(xs, first.values):
                ys = [done[t.key]['metrics'][metric] for t in tasks
                      if t.key in done and t.values[0][1] == value
                      and tuple(v for _, v in t.values[1:]) == group
                      and isinstance(done[t.key]['metrics'].get(metric), (int, float))]
                if ys:
                    at.append(x)
                    means.append(sum(ys) / len(ys))
                    lows.append(min(ys))
                    highs.append(max(ys))
            if not at:
                continue
            label = ', '.join(f'{s.name}={v}' for s, v in zip(swept[1:], group)) or None
            ax.errorbar(at, means, yerr=[[m - lo for m, lo in zip(means, lows)],
                                         [hi - m for m, hi in zip(means, highs)]],
                        marker='o', capsize=3, label=label)
        ax.set_title(metric, fontsize=9)
        ax.set_xlabel(first.label)
        if not numeric:
            ax.set_xticks(xs, [str(v) for v in first.values])
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(metrics):]:
        ax.set_visible(False)
    fig.suptitle(f'{title}\n(mean over seeds, bars: min-max)', fontsize=10)
    fig.tight_layout()
    path = directory / 'sweep.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
