"""Taichi device functions of step maps stored as nested cubic B-spline grids (always f64).

Only device functions and the layout live here (imported after `ti.init`); the kernels
are in `_ti_stepmap_build` (seed, compose, check) and `_ti_stepmap_eval` (trajectories,
Jacobians, scores); `_stepmap_cache.py` and `_squaring.py` allocate the buffers and launch
them.

A map Φ (path frame, µm) is a displacement D(q) = Φ(q) − q on y >= 0 (Φ(x, −y) is Φ(x, y)
mirrored) held as G grids, finest first, in one flat coefficient array:

    coef: f64 (M,), grid g's B-spline coefficients at coef[offset_g + 2 (j nx_g + i) + c]
    grids: f64 (G, GRID_COLUMNS), one row per grid (see the column indices below)

    index: i32 (J, ny, nx), the grid that serves each index cell of the box, per map
    meta: f64 (J, META_SIZE), [box half-width, 1/index cell, outer x, outer y, outer grid]

A single map is a set of J = 1; a set of J maps (one per scan count, for one decision)
concatenates their coefficients and grid rows, and each map's index names its own rows.
The device functions take a set as one template tuple `maps` = (coef, grids, index, meta).

A point uses the finest grid whose valid rectangle x_lo <= x <= x_hi, y_lo <= |y| <= y_hi
holds it. Inside the box |x|, |y| < half-width, every rectangle is a union of index cells,
so one index read finds it; in the outer ring, the outer grid; beyond every grid, one RK4
step of the scan-averaged far field over the map's scan count (`_ti_field.far_step`, with
mp the multipole series and far = [a², Y, scale]). Node (i, j) of grid g sits at
(x0 + i h, y0 + j h).
"""

import taichi as ti

from ._ti_field import far_step
from ._ti_spline import gradient_flat, sample_flat

f64 = ti.f64
i32 = ti.i32

X_LO, X_HI, Y_LO, Y_HI, X0, Y0, INV_H, NX, NY, OFFSET, H = range(11)
GRID_COLUMNS = 11
META_HALF, META_INV_S, META_OUTER_X, META_OUTER_Y, META_OUTER_G = range(5)
META_SIZE = 5


@ti.func
def grid_of(maps: ti.template(), m, x, ay):
    """The grid serving (x, |y|) in map m of a set: the index cell's inside the box,
    the outer ring's beyond it, −1 beyond every grid."""
    index = ti.static(maps[2])
    meta = ti.static(maps[3])
    g = -1
    half = meta[m, META_HALF]
    if ti.abs(x) < half and ay < half:
        ix = ti.min(ti.cast((x + half) * meta[m, META_INV_S], i32), index.shape[2] - 1)
        iy = ti.min(ti.cast(ay * meta[m, META_INV_S], i32), index.shape[1] - 1)
        g = index[m, iy, ix]
    elif ti.abs(x) <= meta[m, META_OUTER_X] and ay <= meta[m, META_OUTER_Y]:
        g = ti.cast(meta[m, META_OUTER_G], i32)
    return g


@ti.func
def _grid_coordinates(grids: ti.template(), g, x, ay):
    return (x - grids[g, X0]) * grids[g, INV_H], (ay - grids[g, Y0]) * grids[g, INV_H]


@ti.func
def sample(maps: ti.template(), g, x, ay):
    """D at (x, |y|) on grid g (no mirroring)."""
    grids = ti.static(maps[1])
    ux, uy = _grid_coordinates(grids, g, x, ay)
    offset = ti.cast(grids[g, OFFSET], i32)
    return sample_flat(maps[0], offset, ti.cast(grids[g, NX], i32), ux, uy, f64)


@ti.func
def gradient(maps: ti.template(), g, x, ay):
    """(∂Dx/∂x, ∂Dx/∂y, ∂Dy/∂x, ∂Dy/∂y) at (x, |y|) on grid g."""
    grids = ti.static(maps[1])
    ux, uy = _grid_coordinates(grids, g, x, ay)
    offset = ti.cast(grids[g, OFFSET], i32)
    nx = ti.cast(grids[g, NX], i32)
    return gradient_flat(maps[0], offset, nx, ux, uy, grids[g, INV_H], f64)


@ti.func
def apply(maps: ti.template(), m, scans, qx, qy, mp: ti.template(), far: ti.template()):
    """Φ(q) for map m of a set, a map of `scans` scans."""
    ay = ti.abs(qy)
    g = grid_of(maps, m, qx, ay)
    rx = qx
    ry = qy
    if g >= 0:
        dx, dy = sample(maps, g, qx, ay)
        if qy < 0:
            dy = -dy
        rx += dx
        ry += dy
    else:
        rx, ry = far_step(qx, qy, scans, mp, far)
    return rx, ry


@ti.func
def composed(
    maps_a: ti.template(),
    scans_a,
    maps_b: ti.template(),
    scans_b,
    x,
    y,
    mp: ti.template(),
    far: ti.template(),
):
    """Φ_a(Φ_b(x, y)) for the single maps a and b (of scans_a and scans_b scans)."""
    bx, by = apply(maps_b, 0, scans_b, x, y, mp, far)
    return apply(maps_a, 0, scans_a, bx, by, mp, far)


@ti.func
def jacobian(maps: ti.template(), m, scans, qx, qy, mp: ti.template(), far: ti.template()):
    """∂Φ/∂q in the path frame (2 × 2)."""
    ay = ti.abs(qy)
    g = grid_of(maps, m, qx, ay)
    j = ti.Matrix([[1.0, 0.0], [0.0, 1.0]], dt=f64)
    if g >= 0:
        d = gradient(maps, g, qx, ay)
        sy = 1.0
        if qy < 0:
            sy = -1.0
        # D_x(x, y) = D'_x(x, |y|), D_y(x, y) = sign(y) D'_y(x, |y|)
        j[0, 0] += d[0]
        j[0, 1] += sy * d[1]
        j[1, 0] += sy * d[2]
        j[1, 1] += d[3]
    else:
        h = 1e-3
        px, py = far_step(qx + h, qy, scans, mp, far)
        mx, my = far_step(qx - h, qy, scans, mp, far)
        ux, uy = far_step(qx, qy + h, scans, mp, far)
        dx, dy = far_step(qx, qy - h, scans, mp, far)
        j = ti.Matrix(
            [
                [(px - mx) / (2 * h), (ux - dx) / (2 * h)],
                [(py - my) / (2 * h), (uy - dy) / (2 * h)],
            ],
            dt=f64,
        )
    return j
