"""Building Φ_n by repeated squaring: Φ₂ₖ = Φₖ ∘ Φₖ, then Φₐ₊ᵦ = Φₐ ∘ Φᵦ over n's binary digits.

Every map here is a `Level`: nested cubic B-spline grids of the displacement on device
(layout in `_ti_stepmap`). Φ₁ comes from the per-scan table, Φ₁(q) = q + v d(q).

A composition T = Φₐ ∘ Φᵦ gets its node values from two look-ups, Φₐ(Φᵦ(node)), and is
then checked against that same two-look-up value at the centres of its cells. Where the
spline misses it by more than `tolerance_nm`, a patch of half the spacing covers those
cells (a bounding box per cluster), and the patch is checked in turn, down to
`fine_spacing / 2**max_refinements`. A composition starts from its inputs' layouts, so
refinement found for Φₖ carries on to Φ₂ₖ. This places the patches where the closed
cell orbits near (0, ±7 µm) make Φ least smooth, without hand-placed boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _ti_spline as spline
from . import _ti_stepmap as tsm
from . import _ti_stepmap_build as build
from ._runtime import to_device

PAD = 16
"""Padding nodes beyond each grid's valid rectangle: the prefilter's boundary choice
decays as 0.268^16 ≈ 7e-10 by the time it reaches the rectangle."""
MAX_GRIDS = 96
"""Most grids in one map (a look-up finds its grid with one index read, whatever the
count; each grid costs a few kernel launches per composition)."""
CLUSTER_GAP_CELLS = 12
"""Bad cells this many cells apart or more get separate patches."""
STRIP_CELLS = 32
"""Rows of bad cells one patch rectangle spans at most."""


@dataclass(frozen=True)
class Rect:
    """A grid's valid rectangle x_lo <= x <= x_hi, y_lo <= |y| <= y_hi [µm] and spacing h."""

    x_lo: float
    x_hi: float
    y_lo: float
    y_hi: float
    h: float


@dataclass
class Level:
    """One map Φ_scans on device: flat coefficients, grid table (G, 11), the box's index
    of grids, and the rectangles they came from."""

    scans: int
    coef: Any  # ti.ndarray f64 (M,)
    grids: np.ndarray  # (G, GRID_COLUMNS), finest first
    index: np.ndarray  # (niy, nix) int32
    meta: np.ndarray  # (META_SIZE,)
    device: tuple  # (coef, grids, index, meta) as the kernels take them
    rects: tuple[Rect, ...]
    worst_estimate_nm: float = 0.0
    unresolved_cells: int = 0
    checked: bool = False
    error_bound_nm: float = 0.0

    @property
    def nbytes(self) -> int:
        nodes = int(self.grids[:, tsm.NX] @ self.grids[:, tsm.NY])
        return nodes * 16 + self.grids.nbytes + self.index.nbytes


def _grid_rows(rects: tuple[Rect, ...]) -> np.ndarray:
    rows = np.zeros((len(rects), tsm.GRID_COLUMNS))
    offset = 0
    for g, r in enumerate(rects):
        nx = math.ceil((r.x_hi - r.x_lo) / r.h - 1e-9) + 1 + 2 * PAD
        ny = math.ceil((r.y_hi - r.y_lo) / r.h - 1e-9) + 1 + 2 * PAD
        rows[g] = [
            r.x_lo,
            r.x_hi,
            r.y_lo,
            r.y_hi,
            r.x_lo - PAD * r.h,
            r.y_lo - PAD * r.h,
            1.0 / r.h,
            nx,
            ny,
            offset,
            r.h,
        ]
        offset += 2 * nx * ny
    return rows


def _order(rects) -> tuple[Rect, ...]:
    """Finest first (look-ups take the first grid that holds a point); duplicates once."""
    return tuple(sorted(set(rects), key=lambda r: (r.h, r.x_lo, r.y_lo, r.x_hi, r.y_hi)))


def _clusters(points: np.ndarray, gap: float) -> list[np.ndarray]:
    """Split points (M, 2) where their sorted x or y leave a gap >= `gap`."""
    out = []
    stack = [points]
    while stack:
        p = stack.pop()
        for axis in (1, 0):
            v = np.sort(p[:, axis])
            jumps = np.flatnonzero(np.diff(v) >= gap)
            if len(jumps):
                cut = 0.5 * (v[jumps[0]] + v[jumps[0] + 1])
                stack.append(p[p[:, axis] < cut])
                stack.append(p[p[:, axis] >= cut])
                break
        else:
            out.append(p)
    return out


class Builder:
    """Compositions and checks of `Level`s for one set of `MapConstants`.

    Args:
        constants: the per-scan table and far-field constants (`MapConstants`).
        base: the base layout (fine, box, outer rectangles); the box's rectangle is the
            one centred on 0 that the index covers, the outer one the largest.
        index_cell: the index cell [µm]; every rectangle inside the box is snapped to it.
        tolerance_nm: the error estimate a patch must get under [nm].
        min_spacing: the finest patch spacing allowed [µm].
    """

    def __init__(
        self, constants, *, base, index_cell: float, tolerance_nm: float, min_spacing: float
    ) -> None:
        import taichi as ti

        self._ti = ti
        self.c = constants
        self.tol = tolerance_nm * 1e-3
        self.min_spacing = min_spacing
        self.s = index_cell
        self.outer = max(base, key=lambda r: r.x_hi)
        self.box = max((r for r in base if r is not self.outer), key=lambda r: r.x_hi)
        self.half = self.box.x_hi
        self.base = tuple(base)
        self._nix = round(2 * self.half / self.s)
        self._niy = round(self.half / self.s)

    # -- device arrays -------------------------------------------------------------------
    def _alloc(self, size: int):
        return self._ti.ndarray(dtype=self._ti.f64, shape=(max(1, size),))

    def _index(self, rects: tuple[Rect, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The box's grid index (coarsest painted first, finest last) and the meta row."""
        idx = np.full((self._niy, self._nix), -1, dtype=np.int32)
        outer_g = rects.index(self.outer)
        for g in range(len(rects) - 1, -1, -1):
            r = rects[g]
            i0 = max(0, round((r.x_lo + self.half) / self.s))
            i1 = min(self._nix, round((r.x_hi + self.half) / self.s))
            j0 = max(0, round(r.y_lo / self.s))
            j1 = min(self._niy, round(r.y_hi / self.s))
            idx[j0:j1, i0:i1] = g
        if (idx < 0).any():
            raise AssertionError("step-map index: the box grid must cover the box")
        meta = np.array([self.half, 1.0 / self.s, self.outer.x_hi, self.outer.y_hi, outer_g])
        return idx, meta

    def _fill(self, coef, rows: np.ndarray, which, a: Level | None, b: Level | None) -> None:
        """Node values of the grids `which` (indices into rows), then their prefilter."""
        c = self.c
        for g in which:
            x0, y0, _, nx, ny, off, h = rows[g][4:]
            nx, ny, off = int(nx), int(ny), int(off)
            if a is None or b is None:
                build.seed_grid(
                    coef, off, nx, ny, x0, y0, h, c.table, c.multipole, c.table_geo, c.scale
                )
            else:
                build.compose_grid(
                    coef, off, nx, ny, x0, y0, h,
                    *a.device, float(a.scans), *b.device, float(b.scans),
                    c.multipole, c.far,
                )  # fmt: skip
            spline.prefilter_rows(coef, off, nx, ny, min(nx, spline.PREFILTER_HORIZON))
            spline.prefilter_columns(coef, off, nx, ny, min(ny, spline.PREFILTER_HORIZON))

    def _make(self, rects, scans: int, a: Level | None, b: Level | None, old: Level | None):
        rects = _order(rects)
        rows = _grid_rows(rects)
        size = int(2 * rows[:, tsm.NX] @ rows[:, tsm.NY])
        coef = self._alloc(size)
        todo: list[int] = list(range(len(rects)))
        if old is not None:
            # Keep the grids already computed: copy their coefficients over.
            host = old.coef.to_numpy()
            new = np.zeros(max(1, size))
            keep = {r: g for g, r in enumerate(old.rects)}
            todo = []
            for g, r in enumerate(rects):
                if r in keep:
                    go = keep[r]
                    n_ = 2 * int(old.grids[go, tsm.NX] * old.grids[go, tsm.NY])
                    o0, n0 = int(old.grids[go, tsm.OFFSET]), int(rows[g, tsm.OFFSET])
                    new[n0 : n0 + n_] = host[o0 : o0 + n_]
                else:
                    todo.append(g)
            coef.from_numpy(new)
        idx, meta = self._index(rects)
        device = (coef, to_device(rows), to_device(idx[None]), to_device(meta[None]))
        self._fill(coef, rows, todo, a, b)
        return Level(scans, coef, rows, idx, meta, device, rects), todo

    # -- maps ----------------------------------------------------------------------------
    def seed(self) -> Level:
        """Φ₁ on the base grids, from the per-scan table."""
        level, _ = self._make(self.base, 1, None, None, None)
        level.checked = True
        return level

    def compose(self, a: Level, b: Level, *, check: bool = True) -> Level:
        """Φₐ ∘ Φᵦ (a has the fewer scans or the same), refined by the error estimate
        when `check` (else on the inputs' layouts, unchecked)."""
        rects = tuple(b.rects) + tuple(a.rects)
        t, new = self._make(rects, a.scans + b.scans, a, b, None)
        worst = 0.0
        unresolved = 0
        while check and new:
            bad_rects: list[Rect] = []
            for g in new:
                err = self._check(t, g, a, b)
                r = t.rects[g]
                worst_g = float(err.max()) if err.size else 0.0
                bad = err > self.tol
                if not bad.any():
                    worst = max(worst, worst_g)
                    continue
                refinable = (
                    r is not self.outer
                    and r.h / 2 >= self.min_spacing * (1 - 1e-9)
                    and len(t.rects) + len(bad_rects) < MAX_GRIDS
                )
                if not refinable:
                    worst = max(worst, worst_g)
                    unresolved += int(bad.sum())
                    continue
                bad_rects.extend(self._patches(r, bad))
            if not bad_rects:
                break
            t, new = self._make(t.rects + tuple(bad_rects), t.scans, a, b, t)
        t.worst_estimate_nm = worst * 1e3
        t.unresolved_cells = unresolved
        t.checked = check
        return t

    def _check(self, t: Level, g: int, a: Level, b: Level) -> np.ndarray:
        """Error estimate [µm] at the cell centres of grid g, shape (cy, cx); −1 where
        another grid serves the centre."""
        r = t.rects[g]
        cx = max(1, math.ceil((r.x_hi - r.x_lo) / r.h - 1e-9))
        cy = max(1, math.ceil((r.y_hi - r.y_lo) / r.h - 1e-9))
        err = self._alloc(cx * cy)
        c = self.c
        build.check_cells(
            err, g, cx, cy, r.x_lo, r.y_lo, r.h,
            *t.device, float(t.scans), *a.device, float(a.scans), *b.device, float(b.scans),
            c.multipole, c.far,
        )  # fmt: skip
        return err.to_numpy()[: cx * cy].reshape(cy, cx)

    def _patches(self, r: Rect, bad: np.ndarray) -> list[Rect]:
        """Half-spacing patches over the bad cells (cy, cx) of the grid with rectangle r,
        inside the box and snapped to index cells: per cluster of bad cells, one rectangle
        per strip of `STRIP_CELLS` rows and cluster within it (so that a ring of bad cells
        around a cell orbit does not become one filled box)."""
        j, i = np.nonzero(bad)
        centres = np.column_stack([r.x_lo + (i + 0.5) * r.h, r.y_lo + (j + 0.5) * r.h])
        margin = 3 * r.h
        gap = CLUSTER_GAP_CELLS * r.h
        s = self.s
        out = []
        for cluster in _clusters(centres, gap):
            strip = np.floor((cluster[:, 1] - cluster[:, 1].min()) / (STRIP_CELLS * r.h))
            for k in np.unique(strip):
                for p in _clusters(cluster[strip == k], gap):
                    x_lo = max(r.x_lo, -self.half, p[:, 0].min() - margin)
                    x_hi = min(r.x_hi, self.half, p[:, 0].max() + margin)
                    y_lo = max(r.y_lo, 0.0, p[:, 1].min() - margin)
                    y_hi = min(r.y_hi, self.half, p[:, 1].max() + margin)
                    if y_lo < 4 * s:
                        y_lo = 0.0
                    out.append(
                        Rect(
                            snap_down(x_lo, s),
                            snap_up(x_hi, s),
                            snap_down(y_lo, s),
                            snap_up(y_hi, s),
                            r.h / 2,
                        )
                    )
        return out

    def to_host(self, t: Level) -> np.ndarray:
        """The coefficients as a numpy array (M,)."""
        size = int(2 * t.grids[:, tsm.NX] @ t.grids[:, tsm.NY])
        return t.coef.to_numpy()[:size]


def snap_down(x: float, s: float) -> float:
    """x rounded down to a multiple of s (to 1e-9 of a cell)."""
    return math.floor(x / s + 1e-9) * s


def snap_up(x: float, s: float) -> float:
    """x rounded up to a multiple of s (to 1e-9 of a cell)."""
    return math.ceil(x / s - 1e-9) * s
