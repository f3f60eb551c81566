"""Taichi kernels that build step maps: Φ₁ from the per-scan table, compositions Φ_a ∘ Φ_b,
and their error estimate (always f64; layout in `_ti_stepmap`).

Only kernels live here (imported after `ti.init`); `_squaring.py` launches them. A grid is
written at out[offset + 2 (j nx + i) + c] for its nx × ny nodes (x0 + i h, y0 + j h) [µm],
as node values: `_ti_spline.prefilter_rows` and `prefilter_columns` turn them into
B-spline coefficients afterwards. A single map is passed as (coef, grids, index, meta,
scans), mp is the multipole series and far = [a², Y, scale] (see `_ti_stepmap`).
"""

import taichi as ti

from ._ti_field import field_table
from ._ti_stepmap import apply, composed, grid_of
from ._ti_types import f64_1, f64_2, f64_3, i32_3

f64 = ti.f64
i32 = ti.i32


@ti.func
def _put(out: ti.template(), offset, nx, j, i, vx, vy):
    """Both components of node (i, j) of the grid at out[offset]."""
    k = offset + 2 * (j * nx + i)
    out[k] = vx
    out[k + 1] = vy


@ti.kernel
def seed_grid(
    out: f64_1, offset: i32, nx: i32, ny: i32, x0: f64, y0: f64, h: f64,
    tab: f64_3, mp: f64_1, tab_geo: f64_1, scale: f64,
):  # fmt: skip
    """D₁ = scale · ∫A²F at grid nodes, from the per-scan table (tab_geo = [X, Y, x_origin,
    y_origin, 1/h, a²], see `_ti_field.field_table`)."""
    for j, i in ti.ndrange(ny, nx):
        geo = ti.Vector([tab_geo[k] for k in ti.static(range(6))])
        fr, fi = field_table(x0 + i * h, y0 + j * h, tab, mp, geo, f64)
        _put(out, offset, nx, j, i, scale * fr, scale * fi)


@ti.kernel
def compose_grid(
    out: f64_1, offset: i32, nx: i32, ny: i32, x0: f64, y0: f64, h: f64,
    coef_a: f64_1, grids_a: f64_2, index_a: i32_3, meta_a: f64_2, scans_a: f64,
    coef_b: f64_1, grids_b: f64_2, index_b: i32_3, meta_b: f64_2, scans_b: f64,
    mp: f64_1, far: f64_1,
):  # fmt: skip
    """D of Φ_a ∘ Φ_b at grid nodes (node values; prefilter them afterwards)."""
    for j, i in ti.ndrange(ny, nx):
        x = x0 + i * h
        y = y0 + j * h
        ax, ay = composed(
            (coef_a, grids_a, index_a, meta_a), scans_a,
            (coef_b, grids_b, index_b, meta_b), scans_b, x, y, mp, far,
        )  # fmt: skip
        _put(out, offset, nx, j, i, ax - x, ay - y)


@ti.kernel
def check_cells(
    err: f64_1, g: i32, cx: i32, cy: i32, x_lo: f64, y_lo: f64, h: f64,
    coef_t: f64_1, grids_t: f64_2, index_t: i32_3, meta_t: f64_2, scans_t: f64,
    coef_a: f64_1, grids_a: f64_2, index_a: i32_3, meta_a: f64_2, scans_a: f64,
    coef_b: f64_1, grids_b: f64_2, index_b: i32_3, meta_b: f64_2, scans_b: f64,
    mp: f64_1, far: f64_1,
):  # fmt: skip
    """|T(c) − Φ_a(Φ_b(c))| [µm] at the centres c of grid g's cx × cy cells (from
    (x_lo, y_lo), spacing h) that g serves in T; −1 where a finer grid serves the centre."""
    for j, i in ti.ndrange(cy, cx):
        x = x_lo + (i + 0.5) * h
        y = y_lo + (j + 0.5) * h
        e = -1.0
        if grid_of((coef_t, grids_t, index_t, meta_t), 0, x, y) == g:
            tx, ty = apply((coef_t, grids_t, index_t, meta_t), 0, scans_t, x, y, mp, far)
            ax, ay = composed(
                (coef_a, grids_a, index_a, meta_a), scans_a,
                (coef_b, grids_b, index_b, meta_b), scans_b, x, y, mp, far,
            )  # fmt: skip
            e = ti.sqrt((tx - ax) ** 2 + (ty - ay) ** 2)
        err[j * cx + i] = e
