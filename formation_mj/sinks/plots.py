"""Headless matplotlib helpers (the Agg canvas, no pyplot and no global backend state).

Used by ``formation-mj compare`` (the error-norm overlay) and :mod:`formation_mj.commands.reproduce`
(the report's figures). PNGs are written with a small palette-friendly DPI so they stay well
under 300 KB.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

# Tableau 10, as in the rerun recordings.
COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
          "#bcbd22", "#17becf"]
DPI = 100


def series_color(k: int) -> str:
    return COLORS[k % len(COLORS)]


def new_figure(width: float, height: float, nrows: int = 1, ncols: int = 1, *, layout: str | None = "constrained",
               **kwargs):
    """A figure on its own Agg canvas and its axes (``Figure.subplots`` semantics). ``layout``
    None: fixed margins set by the caller (the constrained layout draws the figure twice)."""
    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def save(fig, path) -> None:
    """Writes the figure as a PNG (whatever the file's suffix: staged names end in .png)."""
    fig.savefig(Path(path), dpi=DPI, format="png", metadata={"Software": None})
