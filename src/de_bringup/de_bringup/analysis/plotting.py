"""
The figures' matplotlib: the Agg backend (no display needed), the grid, SI prefixes, saving.

Every figure of the analyses and of ``de_bag plot`` is drawn with :func:`pyplot` and written
with :func:`save`; matplotlib is imported on the first figure only (a table needs none).
:func:`si_prefix` gives an axis its unit with the prefix its data need (mm, kV, \u00b5A).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

GRID_ALPHA = 0.3  # the light grid of every panel
SI_PREFIXES = {-12: 'p', -9: 'n', -6: '\u00b5', -3: 'm', 0: '', 3: 'k', 6: 'M', 9: 'G'}
PREFIXED_UNITS = frozenset({'m', 's', 'V', 'A', 'F', 'C', 'J', 'N', 'W', 'Hz', 'ohm', 'Pa'})
LOWEST_SHOWN = 0.3  # a prefix puts the largest magnitude in [0.3, 300): 0.4 mm, 150 V, 19 mJ


def si_prefix(unit: str | None, values, *, largest: int = 9) -> tuple[str | None, float]:
    """
    ``(prefixed unit, factor)`` for an axis of the arrays ``values`` in the SI ``unit``: the
    prefix that puts the largest finite magnitude in [0.3, 300) (4e-4 m: mm, 1.5e-5 A: \u00b5A),
    its power of ten at most ``largest`` (0 for a time axis: 120 s, not 0.12 ks); a unit that
    takes no prefix (``1``, ``1/s``, ``m or V``, None) or no finite value: ``(unit, 1.0)``.
    """
    if unit not in PREFIXED_UNITS:
        return unit, 1.0
    peak = 0.0
    for v in values:
        v = np.abs(np.asarray(v, dtype=float))
        v = v[np.isfinite(v)]
        if v.size:
            peak = max(peak, float(v.max()))
    if peak <= 0.0:
        return unit, 1.0
    exponent = 3 * math.floor(math.log10(peak / LOWEST_SHOWN) / 3)
    exponent = min(max(exponent, min(SI_PREFIXES)), largest, max(SI_PREFIXES))
    return SI_PREFIXES[exponent] + unit, 10.0 ** -exponent


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (PNG, SVG, PDF files; no display)."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def grid(ax) -> None:
    """The light grid of a panel."""
    ax.grid(True, alpha=GRID_ALPHA)


def save(fig, path: Path | str, *, dpi: int) -> Path:
    """
    Lay ``fig`` out (tight, unless it has a layout of its own), write it to ``path`` (suffix:
    format) at ``dpi``, close it; ``path``.
    """
    try:
        if fig.get_layout_engine() is None:
            fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
        pyplot().close(fig)
    return Path(path)
