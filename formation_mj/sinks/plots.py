"""Headless matplotlib helpers (the Agg canvas, no pyplot and no global backend state).

Used by ``formation-mj run`` (:mod:`formation_mj.sinks.run_figure`), ``formation-mj compare`` (the
error-norm overlay) and :mod:`formation_mj.commands.reproduce` (the report's figures): the canvas,
the PNG writer, line thinning (:func:`thin_lines`) and a legend placed off the curves
(:func:`place_legend`). PNGs are written with a small palette-friendly DPI so they stay well
under 300 KB.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.path import Path as DrawnPath
from matplotlib.ticker import LogFormatterSciNotation
from matplotlib.transforms import Bbox

# Tableau 10, as in the rerun recordings.
COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
          "#bcbd22", "#17becf"]
DPI = 100


def series_color(k: int) -> str:
    return COLORS[k % len(COLORS)]


_DECADE = re.compile(r"\$\\mathdefault\{10\^\{(-?\d+)\}\}\$")
_SUPERSCRIPT = str.maketrans("-0123456789", "\u207b\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079")


class SuperscriptLogFormatter(LogFormatterSciNotation):
    """matplotlib's log-axis labels, the decades written 10⁻¹⁶ in plain text rather than as
    mathtext ``$\\mathdefault{10^{-16}}$``: the same labels on the same ticks, without parsing
    TeX (about 15 ms a label, a tenth of the run figure). Any other label (2×10⁻⁵ on a short
    axis) stays matplotlib's own."""

    def __call__(self, x, pos=None):
        label = super().__call__(x, pos)
        decade = _DECADE.fullmatch(label)
        return "10" + decade.group(1).translate(_SUPERSCRIPT) if decade else label


def new_figure(width: float, height: float, nrows: int = 1, ncols: int = 1, *, layout: str | None = "constrained",
               **kwargs):
    """A figure on its own Agg canvas and its axes (``Figure.subplots`` semantics). ``layout``
    None: fixed margins set by the caller (the constrained layout draws the figure twice)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def new_canvas(width: float, height: float):
    """An empty figure (no axes) on its own Agg canvas, ``width`` x ``height`` inches at :data:`DPI`."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout=None)
    FigureCanvasAgg(fig)
    return fig


def save(fig, path, *, compress_level: int | None = None) -> None:
    """Writes the figure as a PNG (whatever the file's suffix: staged names end in .png).

    ``compress_level`` None: matplotlib's ``savefig`` (zlib level 6, RGBA). Else Pillow writes
    the canvas itself at that zlib level (1 fastest ... 9 smallest) and, when every pixel is
    opaque, as RGB: the same pixels, the same DPI, no metadata (for a 1500 x 860 figure, level 1
    RGB takes about half the encoding time of level 6 RGBA and the file is ~5% smaller)."""
    if compress_level is None:
        fig.savefig(Path(path), dpi=DPI, format="png", metadata={"Software": None})
        return
    from PIL import Image

    if fig.dpi != DPI:  # (the canvas is drawn at the figure's own dpi)
        fig.set_dpi(DPI)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    pixels = np.ascontiguousarray(rgba[..., :3]) if (rgba[..., 3] == 255).all() else np.ascontiguousarray(rgba)
    Image.fromarray(pixels).save(Path(path), format="png", compress_level=int(compress_level), dpi=(DPI, DPI))


def m4_rows(columns: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The rows of a line to draw so that it covers the pixels the whole line covers (M4:
    Jugel et al., "M4: a visualization-oriented time series data aggregation", VLDB 2014).

    Per run of equal ``columns`` (one pixel column each): its first and last rows and the rows of
    its smallest and largest finite ``y``, so every column keeps its peaks, its floor and its
    joins to the neighbouring columns; every non-finite row is kept too (a NaN breaks the line,
    as it did). Args: ``columns`` (N,) nondecreasing pixel columns (ints), ``y`` (N,). Returns
    the sorted row indices (M,), M <= N (at most 4 per column plus the non-finite rows).
    """
    columns = np.asarray(columns)
    y = np.asarray(y, dtype=np.float64)
    N = len(y)
    if N <= 2:
        return np.arange(N)
    starts = np.flatnonzero(np.r_[True, columns[1:] != columns[:-1]])
    ends = np.r_[starts[1:], N] - 1
    group = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, N]))
    finite = np.isfinite(y)
    keep = [starts, ends, np.flatnonzero(~finite)]
    for fill, reduce in ((np.inf, np.minimum), (-np.inf, np.maximum)):
        v = np.where(finite, y, fill)
        hits = np.flatnonzero(v == reduce.reduceat(v, starts)[group])  # every row at its column's extreme
        keep.append(hits[np.r_[True, group[hits[1:]] != group[hits[:-1]]]])  # the first in each column
    return np.unique(np.concatenate(keep))


def thin_lines(ax, *, dpi: float = DPI, factor: int = 2) -> None:
    """Replaces every line of ``ax`` that has more than ``factor`` points per pixel column of
    the saved figure by its :func:`m4_rows` (what is drawn stays what it was, at a fraction of
    the points). Call it once the axes' x limits are final (every line added, linear x scale);
    the data limits (hence the axis ranges) were taken from the whole lines and stay."""
    x0, x1 = ax.get_xlim()
    bbox = ax.get_window_extent()
    scale = dpi / ax.figure.dpi  # the bbox is in the figure's own pixels (ax.figure: matplotlib 3.8 too)
    left, width = bbox.x0 * scale, bbox.width * scale
    if not (x1 > x0 and width > 0):
        return
    for line in ax.get_lines():
        if line.get_transform() is not ax.transData:  # (axhline, axvline: axes coordinates in x or y)
            continue
        x, y = np.asarray(line.get_xdata(), dtype=np.float64), np.asarray(line.get_ydata(), dtype=np.float64)
        if x.ndim != 1 or x.shape != y.shape or len(x) <= factor * width or np.any(np.diff(x) < 0):
            continue
        rows = m4_rows(np.floor(left + (x - x0) / (x1 - x0) * width), y)
        line.set_data(x[rows], y[rows])


def place_legend(ax, curves, *, marks=(), rows: int = 24, **kwargs):
    """Adds ``ax``'s legend (``ax.legend(**kwargs)``, one column or two) where it covers no point
    and crosses no segment of the lines ``curves`` and as few of the lines ``marks`` (reference
    lines: a threshold, a time) as it can. The spots tried: the legend's box against the
    axes' right, left and centre, ``rows`` heights from the top down (the first clear one in
    that order; one column before two). Where every spot covers a curve, the one covering the
    fewest (points + segments crossing). Call it once the axes' limits and position are final
    and the curves are as they will be drawn (after :func:`thin_lines`). Returns the legend."""
    renderer = ax.figure.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    paths = [[_drawn_runs(line) for line in group] for group in (curves, marks)]
    best = None
    for ncol in (1, 2):
        legend = ax.legend(ncols=ncol, loc="upper right", **kwargs)  # (its size; "best" would search)
        size = legend.get_window_extent(renderer)
        pad = renderer.points_to_pixels(legend.borderaxespad * legend.prop.get_size_in_points())
        for box in _legend_spots(frame, size.width, size.height, rows, pad=pad):
            score = tuple(sum(_covers(box, runs) for runs in group) for group in paths)
            if best is None or score < best[0]:
                best = (score, ncol, box)
            if best[0] == (0, 0):
                break
        if best[0] == (0, 0):
            break
    _, ncol, box = best
    anchor = ax.transAxes.inverted().transform((box.x0, box.y0))
    return ax.legend(ncols=ncol, loc="lower left", bbox_to_anchor=tuple(anchor), borderaxespad=0, **kwargs)


def _legend_spots(frame, width: float, height: float, rows: int, *, pad: float):
    """The legend boxes (display pixels) :func:`place_legend` tries, in its order of preference."""
    x0, x1 = frame.x0 + pad, frame.x1 - pad - width
    y_top, y_bottom = frame.y1 - pad - height, frame.y0 + pad
    for y in np.linspace(y_top, y_bottom, rows) if y_top > y_bottom else [y_top]:
        for x in (x1, x0, (x0 + x1) / 2):
            yield Bbox.from_bounds(x, y, width, height)


def _drawn_runs(line) -> list:
    """A line as drawn, in display pixels: its finite runs, each (k, 2) (a NaN breaks a line)."""
    xy = line.get_transform().transform_path(line.get_path()).vertices
    ok = np.isfinite(xy).all(axis=1)
    edges = np.flatnonzero(np.diff(np.r_[False, ok, False].astype(np.int8)))
    return [xy[a:b] for a, b in zip(edges[::2], edges[1::2])]


def _covers(box, runs) -> int:
    """How much of a drawn line the box covers: its points inside plus its runs that cross it."""
    inside = sum(int(box.count_contains(xy)) for xy in runs)
    return inside + sum(len(xy) > 1 and DrawnPath(xy).intersects_bbox(box, filled=False) for xy in runs)
