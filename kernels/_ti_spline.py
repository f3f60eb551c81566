"""Taichi cubic B-splines of two-component grids: weights, look-ups and the prefilter.

Node (i, j) of a grid with spacing h sits at (x0 + i h, y0 + j h); a point's grid
coordinates are u = (x − x0)/h, (y − y0)/h. Two layouts of the node coefficients:

* the per-scan table, an ndarray (ny, nx, 2) (`sample_table`);
* a step-map grid, inside one flat f64/f32 array at coef[base + 2 (j nx + i) + c]
  (`sample_flat`, `gradient_flat`, `prefilter_rows`, `prefilter_columns`).
"""

import taichi as ti

from ._ti_types import f64_1

PREFILTER_HORIZON = 40
"""Terms of the prefilter's mirror-boundary start value (0.268^40 ≈ 1e-23)."""


@ti.func
def cubic_weights(f, dt: ti.template()):
    """The four cubic B-spline weights at fraction f ∈ [0, 1) of a cell, as `dt`."""
    return ti.Vector(
        [
            (1 - f) ** 3 / 6,
            (3 * f**3 - 6 * f**2 + 4) / 6,
            (-3 * f**3 + 3 * f**2 + 3 * f + 1) / 6,
            f**3 / 6,
        ],
        dt=dt,
    )


@ti.func
def cubic_weight_derivatives(f, dt: ti.template()):
    """d/df of `cubic_weights`."""
    return ti.Vector(
        [
            -((1 - f) ** 2) / 2,
            (9 * f**2 - 12 * f) / 6,
            (-9 * f**2 + 6 * f + 3) / 6,
            f**2 / 2,
        ],
        dt=dt,
    )


@ti.func
def cell_of(ux, uy, dt: ti.template()):
    """The cell (ix, iy) holding grid coordinates (ux, uy), and the fractions in it."""
    ix = ti.cast(ti.floor(ux), ti.i32)
    iy = ti.cast(ti.floor(uy), ti.i32)
    return ix, iy, ux - ti.cast(ix, dt), uy - ti.cast(iy, dt)


def _splines(read):
    """Look-ups of a grid whose coefficient (j, i, c) is read(store, base, nx, j, i, c)."""

    @ti.func
    def sample(store: ti.template(), base, nx, ux, uy, dt: ti.template()):
        """Both components of the spline at grid coordinates (ux, uy), summed as `dt`."""
        ix, iy, fx, fy = cell_of(ux, uy, dt)
        wx = cubic_weights(fx, dt)
        wy = cubic_weights(fy, dt)
        d0 = dt(0.0)
        d1 = dt(0.0)
        for b in ti.static(range(4)):
            r0 = dt(0.0)
            r1 = dt(0.0)
            for c in ti.static(range(4)):
                r0 += wx[c] * read(store, base, nx, iy - 1 + b, ix - 1 + c, 0)
                r1 += wx[c] * read(store, base, nx, iy - 1 + b, ix - 1 + c, 1)
            d0 += wy[b] * r0
            d1 += wy[b] * r1
        return d0, d1

    @ti.func
    def gradient(store: ti.template(), base, nx, ux, uy, inv_h, dt: ti.template()):
        """(∂D0/∂x, ∂D0/∂y, ∂D1/∂x, ∂D1/∂y) at grid coordinates (ux, uy); inv_h = 1/h."""
        ix, iy, fx, fy = cell_of(ux, uy, dt)
        wx = cubic_weights(fx, dt)
        wy = cubic_weights(fy, dt)
        ddx = cubic_weight_derivatives(fx, dt)
        ddy = cubic_weight_derivatives(fy, dt)
        out = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=dt)
        for b in ti.static(range(4)):
            for c in ti.static(range(4)):
                v0 = read(store, base, nx, iy - 1 + b, ix - 1 + c, 0)
                v1 = read(store, base, nx, iy - 1 + b, ix - 1 + c, 1)
                out[0] += ddx[c] * wy[b] * v0
                out[1] += wx[c] * ddy[b] * v0
                out[2] += ddx[c] * wy[b] * v1
                out[3] += wx[c] * ddy[b] * v1
        return out * inv_h

    return sample, gradient


@ti.func
def _read_table(tab: ti.template(), base, nx, j, i, c):
    return tab[j, i, c]


@ti.func
def _read_flat(coef: ti.template(), base, nx, j, i, c):
    return coef[base + 2 * (j * nx + i) + c]


sample_table, _ = _splines(_read_table)
"""sample_table(tab, 0, 0, ux, uy, dt): the per-scan table (ny, nx, 2) at (ux, uy)."""
sample_flat, gradient_flat = _splines(_read_flat)
"""sample_flat(coef, offset, nx, ux, uy, dt) and gradient_flat(..., inv_h, dt): a grid of
`nx` nodes a row stored from coef[offset]."""


@ti.func
def _prefilter_line(c: ti.template(), base, stride, n, horizon):
    """Cubic B-spline prefilter (mirror boundary, Unser 1991) of the n values
    c[base + stride k], in place."""
    z = ti.sqrt(3.0) - 2.0
    s = 0.0
    zk = 1.0
    for k in range(horizon):
        s += zk * c[base + stride * k]
        zk *= z
    c[base] = s
    for k in range(1, n):
        c[base + stride * k] += z * c[base + stride * (k - 1)]
    c[base + stride * (n - 1)] = (z / (z * z - 1.0)) * (
        c[base + stride * (n - 1)] + z * c[base + stride * (n - 2)]
    )
    for kk in range(n - 1):
        k = n - 2 - kk
        c[base + stride * k] = z * (c[base + stride * (k + 1)] - c[base + stride * k])
    for k in range(n):
        c[base + stride * k] *= 6.0


@ti.kernel
def prefilter_rows(c: f64_1, offset: ti.i32, nx: ti.i32, ny: ti.i32, horizon: ti.i32):
    """The prefilter along x of the grid of nx × ny nodes at c[offset], in place."""
    for j, comp in ti.ndrange(ny, 2):
        _prefilter_line(c, offset + 2 * j * nx + comp, 2, nx, horizon)


@ti.kernel
def prefilter_columns(c: f64_1, offset: ti.i32, nx: ti.i32, ny: ti.i32, horizon: ti.i32):
    """The same along y, in place."""
    for i, comp in ti.ndrange(nx, 2):
        _prefilter_line(c, offset + 2 * i + comp, 2 * nx, ny, horizon)
