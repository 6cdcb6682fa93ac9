"""
The figures' matplotlib: the Agg backend (no display needed), the grid, saving and closing.

Every figure of the analyses and of ``de_bag plot`` is drawn with :func:`pyplot` and written
with :func:`save`; matplotlib is imported on the first figure only (a table needs none).
"""

from __future__ import annotations

from pathlib import Path

GRID_ALPHA = 0.3  # the light grid of every panel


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
    """Lay ``fig`` out, write it to ``path`` (suffix: format) at ``dpi``, close it; ``path``."""
    try:
        fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
        pyplot().close(fig)
    return Path(path)
