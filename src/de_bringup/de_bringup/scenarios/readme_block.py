"""
The README's short results block, made from the results page's summary block alone.

The tube's closed loops (Table III, tube Eq. 12), the main stack rows
(:data:`README_STACK_ROWS`) and how many checks of the summary were met; a test checks that
the README's block is what the page gives.
"""

from __future__ import annotations

from pathlib import Path
import re

from de_bringup.graph.spec import RunError
from de_bringup.scenarios.results_page import BEGIN
from de_bringup.scenarios.results_page import END
from de_bringup.scenarios.results_page import NOTES_LEAD
from de_bringup.scenarios.results_page import TABLE_II_KEYS
from de_bringup.scenarios.results_page import TUBE_SHAPES

# The stack rows the README's short block repeats: one or two per figure, self-sensing runs
# (and the sensor-based switching reduction, the paper's headline claim).
README_STACK_ROWS = (('stack_fig7', 'strain_error_loaded'), ('stack_fig7', 'force_error_loaded'),
                     ('stack_fig8_2pc8_ekf', 'energy_std'),
                     ('stack_fig8_3pc_sensor', 'switching_reduction'),
                     ('stack_fig8_3pc_ekf', 'switching_reduction'),
                     ('stack_fig9_3pc_ekf', 'cutoff_frequency'),
                     ('stack_fig10_3pc_ekf', 'voltage_threshold'),
                     ('stack_fig12_3pc_ekf', 'recovery_time_on'),
                     ('stack_fig14_3pc_ekf', 'recovery_time'))


def update_readme(readme: Path, block: str) -> None:
    """Replace the README's results block (between the markers) with ``block``."""
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        raise RunError(f'{readme} has no results markers ({BEGIN} ... {END})')
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    readme.write_text(head + block + tail)


def _table_rows(block: str) -> list[list[str]]:
    """The cells of every body row of the markdown tables in ``block``."""
    rows = []
    for line in block.splitlines():
        if line.startswith('| ') and not line.startswith('| ---'):
            rows.append([cell.strip() for cell in line.strip().strip('|').split(' | ')])
    return rows


def _missed(rows: list[list[str]]) -> list[str]:
    """The runs (and metrics) whose check failed, named as on the page."""
    missed = []
    for cells in rows:
        name = cells[0].strip('`')
        if name in TUBE_SHAPES:  # closed loop: "paper's method check; improved check"
            for prefix, check in zip(('tube_closed', 'tube_improved'), cells[-1].split('; ')):
                if '**no**' in check:
                    missed.append(f'{prefix}_{name}')
        elif '**no**' in cells[-1]:
            missed.append(f'tube_open_{name}' if name in TABLE_II_KEYS else
                          f'{name} {cells[1]}')
    return missed


def _renumbered_notes(lines: list[str], block: str) -> list[str]:
    """
    ``lines`` with the page's note marks ``[n]`` numbered anew from 1 in their order, and those
    notes listed after them as the page lists them (:data:`NOTES_LEAD`).
    """
    page_notes = dict(re.findall(r'^- \[(\d+)\] (.*)$', block, flags=re.MULTILINE))
    order: list[str] = []

    def renumber(match: re.Match) -> str:
        if match.group(1) not in order:
            order.append(match.group(1))
        return f'[{order.index(match.group(1)) + 1}]'

    lines = [re.sub(r'\[(\d+)\]', renumber, line) if line.startswith('| ') else line
             for line in lines]
    if not order:
        return lines
    return [*lines, NOTES_LEAD, '',
            *(f'- [{k}] {page_notes.get(n, "")}' for k, n in enumerate(order, start=1)), '']


def readme_summary(page: str) -> str:
    """
    The README's short results block from a results page's summary: the tube's closed loops (Table
    III, tube Eq. 12), :data:`README_STACK_ROWS` and the checks met.
    """
    block = page.split(BEGIN, 1)[1].split(END, 1)[0] if BEGIN in page else ''
    rows = _table_rows(block)
    header = [cells for cells in rows if cells[0] == 'reference']
    rows = [cells for cells in rows if cells[0] not in ('reference', 'row', 'scenario')]
    tube = [cells for cells in rows if cells[0] in TUBE_SHAPES]
    stack = {(cells[0].strip('`'), cells[1]): cells for cells in rows
             if cells[0].startswith('`stack_')}
    lines = [BEGIN, '']
    if tube and header:
        lines += ['Tube paper, closed loop (Table III, tube Eq. 12): error % = RMS(reference - '
                  'laser) '
                  '/ range:', '', '| ' + ' | '.join(header[0]) + ' |',
                  '| --- | --- | --- | --- | --- | --- |']
        lines += ['| ' + ' | '.join([c[0], *(x.split(' (')[0] for x in c[1:4]), *c[4:]]) + ' |'
                  for c in tube]
        lines.append('')
    shown = [stack[key] for key in README_STACK_ROWS if key in stack]
    if shown:
        sensor = any(c[0].endswith('_sensor`') for c in shown)
        lines += ['Stack paper, self-sensing (EKF) runs'
                  + (' unless the scenario ends in `_sensor`:' if sensor else ':'), '',
                  '| scenario | metric | unit | ours | paper | check |',
                  '| --- | --- | --- | --- | --- | --- |']
        # the page's cells: scenario, metric, unit, ours, paper, difference, check
        lines += [f'| {c[0]} | {c[1]} | {c[2]} | {c[3]} | {c[4]} | {c[6]} |' for c in shown]
        lines.append('')
    lines = _renumbered_notes(lines, block)
    checks = sum(len(re.findall(r'\byes\b|\*\*no\*\*', cells[-1])) for cells in rows)
    missed = _missed(rows)
    if checks:
        lines += [f'{checks - len(missed)} of {checks} checks of the summary met'
                  + (f'; missed: {", ".join(missed)}' if missed else '')
                  + '. Table II, the cross pairings, every metric and figure: '
                  '[docs/RESULTS.md](docs/RESULTS.md).', '']
    lines.append(END)
    return '\n'.join(lines)


def readme_block(readme: Path) -> str:
    """The results block of a README or page, markers included ('' if none)."""
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        return ''
    return BEGIN + text.split(BEGIN, 1)[1].split(END, 1)[0] + END
