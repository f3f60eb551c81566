"""Plots a person looks at: to rerun (``plots/...`` entities) and to PNG where matplotlib is.

rerun has no log-log scatter view, so `log_loglog` draws one into a 2-D view: decade grid
lines with labels, the points, and a reference line, at ``DECADE`` view units per decade.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

DECADE = 100.0
"""View units per decade in `log_loglog` plots."""

POINT_COLOR = (230, 40, 200)
BOUND_COLOR = (0, 220, 255)
GRID_COLOR = (120, 120, 130, 140)
HIST_COLOR = (86, 180, 233)


def histogram_view(origin: str, name: str):
    """A rerun bar-chart view of a `log_histogram` entity."""
    import rerun.blueprint as rrb

    return rrb.BarChartView(origin=origin, name=name)


def loglog_view(origin: str, name: str):
    """A rerun 2-D view of a `log_loglog` plot."""
    import rerun.blueprint as rrb

    return rrb.Spatial2DView(origin=origin, name=name, background=(16, 16, 20))


def log_histogram(rec, path: str, values, *, bins) -> tuple[np.ndarray, np.ndarray]:
    """A static bar chart of `values` at `path`; returns (counts, edges)."""
    import rerun as rr

    counts, edges = np.histogram(np.asarray(values, dtype=np.float64), bins=bins)
    centres = 0.5 * (edges[:-1] + edges[1:])
    rec.log(
        path,
        rr.BarChart(
            counts.astype(np.float64),
            abscissa=centres,
            widths=np.diff(edges),
            color=HIST_COLOR,
        ),
        static=True,
    )
    return counts, edges


def _decades(values: np.ndarray) -> range:
    lo = math.floor(np.log10(np.min(values)))
    hi = math.ceil(np.log10(np.max(values)))
    return range(lo, max(hi, lo + 1) + 1)


def log_loglog(rec, path: str, x, y, *, bound=None, x_label: str, y_label: str) -> None:
    """A static log-log scatter at `path` (+ optional reference line), with decade labels.

    Args:
        rec: the recording.
        path: entity path of the plot (children: points, bound, grid, labels).
        x, y: positive values, shape (M,).
        bound: (xs, ys) of a reference line, or None.
        x_label, y_label: axis titles (with units).
    """
    import rerun as rr

    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    keep = (x > 0) & (y > 0) & np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    if len(x) == 0:
        return
    dx, dy = _decades(x), _decades(y)

    def to_view(a, b):
        return np.column_stack([DECADE * np.log10(a), -DECADE * np.log10(b)])

    x0, x1 = DECADE * dx[0], DECADE * dx[-1]
    y0, y1 = -DECADE * dy[0], -DECADE * dy[-1]
    grid, labels, label_pos = [], [], []
    for e in dx:
        grid.append([[DECADE * e, y0], [DECADE * e, y1]])
        labels.append(f"{10.0**e:g}")
        label_pos.append([DECADE * e, y0 + 10.0])
    for e in dy:
        grid.append([[x0, -DECADE * e], [x1, -DECADE * e]])
        labels.append(f"{10.0**e:g}")
        label_pos.append([x0 - 22.0, -DECADE * e])
    labels += [x_label, y_label]
    # Axis titles: x centred below the axis, y above the axis' top-left corner.
    label_pos += [[(x0 + x1) / 2, y0 + 26.0], [x0 + 0.5 * (x1 - x0), y1 - 28.0]]
    rec.log(f"{path}/grid", rr.LineStrips2D(grid, radii=0.4, colors=GRID_COLOR), static=True)
    rec.log(
        f"{path}/labels",
        rr.Points2D(label_pos, radii=0.1, labels=labels, show_labels=True, colors=GRID_COLOR),
        static=True,
    )
    rec.log(
        f"{path}/points", rr.Points2D(to_view(x, y), radii=2.0, colors=POINT_COLOR), static=True
    )
    if bound is not None:
        bx, by = (np.asarray(v, dtype=np.float64) for v in bound)
        ok = (bx > 0) & (by > 0)
        rec.log(
            f"{path}/bound",
            rr.LineStrips2D([to_view(bx[ok], by[ok])], radii=1.0, colors=BOUND_COLOR),
            static=True,
        )


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        return None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_available() -> bool:
    """True where matplotlib is installed (the `plot` extra)."""
    return _pyplot() is not None


def png_histogram(file: Path, values, *, bins, xlabel: str, title: str) -> Path | None:
    """A histogram PNG; None without matplotlib."""
    plt = _pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
    ax.hist(np.asarray(values), bins=bins, color="#56b4e9", edgecolor="white")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(file)
    plt.close(fig)
    return file


def png_loglog(
    file: Path, x, y, *, bound=None, bound_label: str = "", xlabel: str, ylabel: str, title: str
) -> Path | None:
    """A log-log scatter PNG (+ reference line); None without matplotlib."""
    plt = _pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
    ax.loglog(x, y, "o", ms=3.5, color="#e628c8", alpha=0.7, label="steps")
    if bound is not None:
        ax.loglog(*bound, "-", color="#00b4d8", label=bound_label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file)
    plt.close(fig)
    return file


def png_series(
    file: Path,
    series: Sequence[tuple[np.ndarray, np.ndarray, str]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    logy: bool = False,
) -> Path | None:
    """Line plots of (x, y, label) series; None without matplotlib."""
    plt = _pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(5, 3.6), dpi=110)
    for xs, ys, label in series:
        ax.plot(xs, ys, label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if len(series) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(file)
    plt.close(fig)
    return file
