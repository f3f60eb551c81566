"""Taichi kernels of step maps stored as nested cubic B-spline grids (always f64).

Only kernels and device functions live here (imported after `ti.init`); `_stepmap.py` and
`_squaring.py` allocate the buffers and launch them.

A map Φ (path frame, µm) is a displacement D(q) = Φ(q) − q on y >= 0 (Φ(x, −y) is Φ(x, y)
mirrored) held as G grids, finest first, in one flat coefficient array:

    coef: f64 (M,), grid g's B-spline coefficients at coef[offset_g + 2 (j nx_g + i) + c]
    grids: f64 (G, GRID_COLUMNS), one row per grid (see the column indices below)

    index: i32 (J, ny, nx), the grid that serves each index cell of the box, per map
    meta: f64 (J, META_SIZE), [box half-width, 1/index cell, outer x, outer y, outer grid]

A single map is a set of J = 1; a set of J maps (one per scan count, for one decision)
concatenates their coefficients and grid rows, and each map's index names its own rows.

A point uses the finest grid whose valid rectangle x_lo <= x <= x_hi, y_lo <= |y| <= y_hi
holds it. Inside the box |x|, |y| < half-width, every rectangle is a union of index cells,
so one index read finds it; in the outer ring, the outer grid; beyond every grid, one RK4
step of the scan-averaged far field over the map's scan count (`far_step`). Node (i, j) of
grid g sits at (x0 + i h, y0 + j h).
"""

import functools

import taichi as ti

from . import _ti_flow

f64 = ti.f64
i32 = ti.i32

X_LO, X_HI, Y_LO, Y_HI, X0, Y0, INV_H, NX, NY, OFFSET, H = range(11)
GRID_COLUMNS = 11
META_HALF, META_INV_S, META_OUTER_X, META_OUTER_Y, META_OUTER_G = range(5)
META_SIZE = 5

nd1 = ti.types.ndarray(dtype=f64, ndim=1)
nd1f = ti.types.ndarray(dtype=ti.f32, ndim=1)
nd2 = ti.types.ndarray(dtype=f64, ndim=2)
nd3 = ti.types.ndarray(dtype=f64, ndim=3)
nd4 = ti.types.ndarray(dtype=f64, ndim=4)
ind1 = ti.types.ndarray(dtype=i32, ndim=1)
ind3 = ti.types.ndarray(dtype=i32, ndim=3)


@functools.cache
def make():
    """The step-map kernels (one set per process; f64 throughout)."""
    flow = _ti_flow.make("f64")
    cubic_weights = flow.cubic_weights
    cubic_weight_derivatives = flow.cubic_weight_derivatives
    far_step = flow.far_step
    field_table = flow.field_table

    @ti.func
    def to_path_frame(co, sn, cx, cy, x, y):
        """A lab point in the frame of a path with centre (cx, cy) and angle (cos, sin)."""
        dx = x - cx
        dy = y - cy
        return co * dx + sn * dy, -sn * dx + co * dy

    @ti.func
    def to_lab_frame(co, sn, cx, cy, qx, qy):
        """The inverse of `to_path_frame`."""
        return cx + co * qx - sn * qy, cy + sn * qx + co * qy

    @ti.func
    def grid_of(index: ti.template(), meta: ti.template(), m, x, ay):
        """The grid serving (x, |y|) in map m of a set: the index cell's inside the box,
        the outer ring's beyond it, −1 beyond every grid."""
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
    def sample(coef: ti.template(), grids: ti.template(), g, x, ay):
        ux = (x - grids[g, X0]) * grids[g, INV_H]
        uy = (ay - grids[g, Y0]) * grids[g, INV_H]
        ix = ti.cast(ti.floor(ux), i32)
        iy = ti.cast(ti.floor(uy), i32)
        wx = cubic_weights(ux - ti.cast(ix, f64), f64)
        wy = cubic_weights(uy - ti.cast(iy, f64), f64)
        nx = ti.cast(grids[g, NX], i32)
        base = ti.cast(grids[g, OFFSET], i32) + 2 * ((iy - 1) * nx + ix - 1)
        dx = 0.0
        dy = 0.0
        for b in ti.static(range(4)):
            rx = 0.0
            ry = 0.0
            row = base + 2 * b * nx
            for c in ti.static(range(4)):
                rx += wx[c] * coef[row + 2 * c]
                ry += wx[c] * coef[row + 2 * c + 1]
            dx += wy[b] * rx
            dy += wy[b] * ry
        return dx, dy

    @ti.func
    def gradient(coef: ti.template(), grids: ti.template(), g, x, ay):
        """(∂Dx/∂x, ∂Dx/∂y, ∂Dy/∂x, ∂Dy/∂y) at (x, |y|) on grid g."""
        ux = (x - grids[g, X0]) * grids[g, INV_H]
        uy = (ay - grids[g, Y0]) * grids[g, INV_H]
        ix = ti.cast(ti.floor(ux), i32)
        iy = ti.cast(ti.floor(uy), i32)
        fx = ux - ti.cast(ix, f64)
        fy = uy - ti.cast(iy, f64)
        wx = cubic_weights(fx, f64)
        wy = cubic_weights(fy, f64)
        ddx = cubic_weight_derivatives(fx, f64)
        ddy = cubic_weight_derivatives(fy, f64)
        nx = ti.cast(grids[g, NX], i32)
        base = ti.cast(grids[g, OFFSET], i32) + 2 * ((iy - 1) * nx + ix - 1)
        out = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=f64)
        for b in ti.static(range(4)):
            for c in ti.static(range(4)):
                k = base + 2 * (b * nx + c)
                v0 = coef[k]
                v1 = coef[k + 1]
                out[0] += ddx[c] * wy[b] * v0
                out[1] += wx[c] * ddy[b] * v0
                out[2] += ddx[c] * wy[b] * v1
                out[3] += wx[c] * ddy[b] * v1
        return out * grids[g, INV_H]

    @ti.func
    def apply(
        coef: ti.template(),
        grids: ti.template(),
        index: ti.template(),
        meta: ti.template(),
        m,
        scans,
        qx,
        qy,
        mp: ti.template(),
        far: ti.template(),
    ):
        """Φ(q) for a map of `scans` scans; far = (a², table y half-width, scale)."""
        ay = ti.abs(qy)
        g = grid_of(index, meta, m, qx, ay)
        rx = qx
        ry = qy
        if g >= 0:
            dx, dy = sample(coef, grids, g, qx, ay)
            if qy < 0:
                dy = -dy
            rx += dx
            ry += dy
        else:
            rx, ry = far_step(qx, qy, scans, mp, far[0], far[1], far[2])
        return rx, ry

    @ti.func
    def jacobian(
        coef: ti.template(),
        grids: ti.template(),
        index: ti.template(),
        meta: ti.template(),
        m,
        scans,
        qx,
        qy,
        mp: ti.template(),
        far: ti.template(),
    ):
        """∂Φ/∂q in the path frame (2 × 2)."""
        ay = ti.abs(qy)
        g = grid_of(index, meta, m, qx, ay)
        j = ti.Matrix([[1.0, 0.0], [0.0, 1.0]], dt=f64)
        if g >= 0:
            d = gradient(coef, grids, g, qx, ay)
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
            px, py = far_step(qx + h, qy, scans, mp, far[0], far[1], far[2])
            mx, my = far_step(qx - h, qy, scans, mp, far[0], far[1], far[2])
            ux, uy = far_step(qx, qy + h, scans, mp, far[0], far[1], far[2])
            dx, dy = far_step(qx, qy - h, scans, mp, far[0], far[1], far[2])
            j = ti.Matrix(
                [
                    [(px - mx) / (2 * h), (ux - dx) / (2 * h)],
                    [(py - my) / (2 * h), (uy - dy) / (2 * h)],
                ],
                dt=f64,
            )
        return j

    # -- building ----------------------------------------------------------------------
    @ti.kernel
    def seed_grid(
        out: nd1,
        offset: i32,
        nx: i32,
        ny: i32,
        x0: f64,
        y0: f64,
        h: f64,
        tab: nd3,
        mp: nd1,
        tab_geo: nd1,
        scale: f64,
    ):
        """D₁ = scale · ∫A²F at grid nodes, from the per-scan table (tab_geo = [X, Y,
        x_origin, y_origin, 1/h, a²])."""
        for j, i in ti.ndrange(ny, nx):
            x = x0 + i * h
            y = y0 + j * h
            fr, fi = field_table(
                x,
                y,
                tab,
                mp,
                tab_geo[0],
                tab_geo[1],
                tab_geo[2],
                tab_geo[3],
                tab_geo[4],
                tab_geo[5],
            )
            k = offset + 2 * (j * nx + i)
            out[k] = scale * fr
            out[k + 1] = scale * fi

    @ti.kernel
    def compose_grid(
        out: nd1,
        offset: i32,
        nx: i32,
        ny: i32,
        x0: f64,
        y0: f64,
        h: f64,
        coef_a: nd1,
        grids_a: nd2,
        index_a: ind3,
        meta_a: nd2,
        scans_a: f64,
        coef_b: nd1,
        grids_b: nd2,
        index_b: ind3,
        meta_b: nd2,
        scans_b: f64,
        mp: nd1,
        far: nd1,
    ):
        """D of Φ_a ∘ Φ_b at grid nodes (node values; prefilter them afterwards)."""
        for j, i in ti.ndrange(ny, nx):
            x = x0 + i * h
            y = y0 + j * h
            bx, by = apply(coef_b, grids_b, index_b, meta_b, 0, scans_b, x, y, mp, far)
            ax, ay = apply(coef_a, grids_a, index_a, meta_a, 0, scans_a, bx, by, mp, far)
            k = offset + 2 * (j * nx + i)
            out[k] = ax - x
            out[k + 1] = ay - y

    @ti.kernel
    def prefilter_rows(c: nd1, offset: i32, nx: i32, ny: i32, horizon: i32):
        """Cubic B-spline prefilter along x (mirror boundary, Unser 1991), in place."""
        z = ti.sqrt(3.0) - 2.0
        for j, comp in ti.ndrange(ny, 2):
            base = offset + 2 * j * nx + comp
            s = 0.0
            zk = 1.0
            for k in range(horizon):
                s += zk * c[base + 2 * k]
                zk *= z
            c[base] = s
            for k in range(1, nx):
                c[base + 2 * k] += z * c[base + 2 * (k - 1)]
            c[base + 2 * (nx - 1)] = (z / (z * z - 1.0)) * (
                c[base + 2 * (nx - 1)] + z * c[base + 2 * (nx - 2)]
            )
            for kk in range(nx - 1):
                k = nx - 2 - kk
                c[base + 2 * k] = z * (c[base + 2 * (k + 1)] - c[base + 2 * k])
            for k in range(nx):
                c[base + 2 * k] *= 6.0

    @ti.kernel
    def prefilter_columns(c: nd1, offset: i32, nx: i32, ny: i32, horizon: i32):
        """The same along y, in place."""
        z = ti.sqrt(3.0) - 2.0
        for i, comp in ti.ndrange(nx, 2):
            base = offset + 2 * i + comp
            st = 2 * nx
            s = 0.0
            zk = 1.0
            for k in range(horizon):
                s += zk * c[base + st * k]
                zk *= z
            c[base] = s
            for k in range(1, ny):
                c[base + st * k] += z * c[base + st * (k - 1)]
            c[base + st * (ny - 1)] = (z / (z * z - 1.0)) * (
                c[base + st * (ny - 1)] + z * c[base + st * (ny - 2)]
            )
            for kk in range(ny - 1):
                k = ny - 2 - kk
                c[base + st * k] = z * (c[base + st * (k + 1)] - c[base + st * k])
            for k in range(ny):
                c[base + st * k] *= 6.0

    @ti.kernel
    def check_cells(
        err: nd1,
        g: i32,
        cx: i32,
        cy: i32,
        x_lo: f64,
        y_lo: f64,
        h: f64,
        coef_t: nd1,
        grids_t: nd2,
        index_t: ind3,
        meta_t: nd2,
        scans_t: f64,
        coef_a: nd1,
        grids_a: nd2,
        index_a: ind3,
        meta_a: nd2,
        scans_a: f64,
        coef_b: nd1,
        grids_b: nd2,
        index_b: ind3,
        meta_b: nd2,
        scans_b: f64,
        mp: nd1,
        far: nd1,
    ):
        """|T(c) − Φ_a(Φ_b(c))| [µm] at the centres of grid g's cells that g serves (−1
        where a finer grid serves the centre)."""
        for j, i in ti.ndrange(cy, cx):
            x = x_lo + (i + 0.5) * h
            y = y_lo + (j + 0.5) * h
            e = -1.0
            if grid_of(index_t, meta_t, 0, x, y) == g:
                tx, ty = apply(coef_t, grids_t, index_t, meta_t, 0, scans_t, x, y, mp, far)
                bx, by = apply(coef_b, grids_b, index_b, meta_b, 0, scans_b, x, y, mp, far)
                ax, ay = apply(coef_a, grids_a, index_a, meta_a, 0, scans_a, bx, by, mp, far)
                e = ti.sqrt((tx - ax) ** 2 + (ty - ay) ** 2)
            err[j * cx + i] = e

    # -- evaluation ----------------------------------------------------------------------
    @ti.kernel
    def trajectories(
        particles: nd2,
        paths: nd2,
        repeats: i32,
        coef: nd1,
        grids: nd2,
        index: ind3,
        meta: nd2,
        scans: f64,
        mp: nd1,
        far: nd1,
        out: nd3,
    ):
        """Φ applied `repeats` times in each path's frame: one look-up per step."""
        for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
            co = ti.cos(paths[c, 2])
            sn = ti.sin(paths[c, 2])
            qx, qy = to_path_frame(
                co, sn, paths[c, 0], paths[c, 1], particles[i, 0], particles[i, 1]
            )
            for _ in range(repeats):
                qx, qy = apply(coef, grids, index, meta, 0, scans, qx, qy, mp, far)
            lx, ly = to_lab_frame(co, sn, paths[c, 0], paths[c, 1], qx, qy)
            out[c, i, 0] = lx
            out[c, i, 1] = ly

    @ti.kernel
    def jacobians(
        particles: nd2,
        paths: nd2,
        coef: nd1,
        grids: nd2,
        index: ind3,
        meta: nd2,
        scans: f64,
        mp: nd1,
        far: nd1,
        out: nd4,
    ):
        """∂Φ/∂p in the lab frame, shape (C, N, 2, 2): J_lab = R J Rᵀ."""
        for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
            co = ti.cos(paths[c, 2])
            sn = ti.sin(paths[c, 2])
            qx, qy = to_path_frame(
                co, sn, paths[c, 0], paths[c, 1], particles[i, 0], particles[i, 1]
            )
            j = jacobian(coef, grids, index, meta, 0, scans, qx, qy, mp, far)
            rot = ti.Matrix([[co, -sn], [sn, co]], dt=f64)
            lab = rot @ j @ rot.transpose()
            for a in ti.static(range(2)):
                for b in ti.static(range(2)):
                    out[c, i, a, b] = lab[a, b]

    # -- decisions: σ per candidate in one kernel ---------------------------------------
    @ti.kernel
    def score(
        particles: nd2,
        paths: nd2,
        which: ind1,
        targets: nd2,
        coef: nd1f,
        grids: nd2,
        index: ind3,
        meta: nd2,
        scans: nd1,
        mp: nd1,
        far: nd1,
        weights: nd1,
        capacity: ti.template(),
        sigma: nd1,
    ):
        """σ = γ·L + δ·V_LJ per candidate c after Φ of map which[c] (paper eqs. 5–7).

        The coefficients are f32 (half the memory traffic of the look-ups; the sums and
        positions stay f64): their rounding moves a position by < 0.01 nm, far below the
        map's 1 nm. weights = [γ, δ, 2d, ε]; targets[i] is particle i's (assigned) target. With
        capacity = 0, L only (δ is ignored); else the final positions stay in a local
        array of `capacity` >= N entries for the pair term. Nothing of shape (C, N, 2)
        is written.
        """
        n_part = particles.shape[0]
        gamma = weights[0]
        delta = weights[1]
        cd = weights[2]
        eps = weights[3]
        cd2 = cd * cd
        for c in range(paths.shape[0]):
            m = which[c]
            co = ti.cos(paths[c, 2])
            sn = ti.sin(paths[c, 2])
            cx = paths[c, 0]
            cy = paths[c, 1]
            ss = 0.0
            px = ti.Vector.zero(f64, max(capacity, 1))
            py = ti.Vector.zero(f64, max(capacity, 1))
            for i in range(n_part):
                qx, qy = to_path_frame(co, sn, cx, cy, particles[i, 0], particles[i, 1])
                qx, qy = apply(coef, grids, index, meta, m, scans[m], qx, qy, mp, far)
                lx, ly = to_lab_frame(co, sn, cx, cy, qx, qy)
                ex = lx - targets[i, 0]
                ey = ly - targets[i, 1]
                ss += ex * ex + ey * ey
                if ti.static(capacity > 0):
                    px[i] = lx
                    py[i] = ly
            s = gamma * ti.sqrt(ss / n_part)
            if ti.static(capacity > 0):
                v = 0.0
                for i in range(n_part):
                    for k in range(i + 1, n_part):
                        rx = px[i] - px[k]
                        ry = py[i] - py[k]
                        r2 = rx * rx + ry * ry
                        if r2 < cd2:  # pairs beyond 2d add nothing: no root, no powers
                            if r2 == 0.0:
                                v = ti.math.inf
                            else:
                                x2 = cd2 / r2
                                x6 = x2 * x2 * x2
                                v += 4.0 * eps * (x6 * x6 - x6)
                s += delta * v
            sigma[c] = s

    return _Kernels(
        score=score,
        apply=apply,
        seed_grid=seed_grid,
        compose_grid=compose_grid,
        prefilter_rows=prefilter_rows,
        prefilter_columns=prefilter_columns,
        check_cells=check_cells,
        trajectories=trajectories,
        jacobians=jacobians,
    )


PREFILTER_HORIZON = 40
"""Terms of the prefilter's mirror-boundary start value (0.268^40 ≈ 1e-23)."""


class _Kernels:
    def __init__(self, **kernels):
        self.__dict__.update(kernels)
