"""Taichi kernels that evaluate step maps: trajectories, Jacobians and candidate scores
(f64 positions; layout in `_ti_stepmap`).

Only kernels live here (imported after `ti.init`); `_stepmap_cache.py` and `_decide.py`
launch them. particles (N, 2) are lab positions [µm], paths (C, 3) rows [cx, cy, θ]
[µm, µm, rad]; a map set is passed as (coef, grids, index, meta) and its scan count(s),
mp is the multipole series and far = [a², Y, scale] (see `_ti_stepmap`).
"""

import taichi as ti

from ._far_tail import ORDER_BY_RADIUS
from ._ti_field import far_scan, far_tail
from ._ti_paths import path_rotation, to_lab_frame, to_path_frame
from ._ti_stepmap import apply, jacobian
from ._ti_types import f32_1, f64_1, f64_2, f64_3, f64_4, i32_1, i32_3

f64 = ti.f64
i32 = ti.i32


@ti.func
def _start(paths: ti.template(), particles: ti.template(), c, i):
    """(cos θ, sin θ) of path c and particle i in its frame, q = R(−θ)(p − c)."""
    co, sn = path_rotation(paths, c)
    qx, qy = to_path_frame(co, sn, paths[c, 0], paths[c, 1], particles[i, 0], particles[i, 1])
    return co, sn, qx, qy


@ti.kernel
def trajectories(
    particles: f64_2, paths: f64_2, repeats: i32, coef: f64_1, grids: f64_2, index: i32_3,
    meta: f64_2, scans: f64, mp: f64_1, far: f64_1, out: f64_3, serial: ti.template(),
):  # fmt: skip
    """Φ applied `repeats` times in each path's frame, out (C, N, 2): one look-up per step;
    `serial` (compile time) runs it on one thread, for work too small to share."""
    ti.loop_config(serialize=serial)
    for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
        co, sn, qx, qy = _start(paths, particles, c, i)
        for _ in range(repeats):
            qx, qy = apply((coef, grids, index, meta), 0, scans, qx, qy, mp, far)
        out[c, i, 0], out[c, i, 1] = to_lab_frame(co, sn, paths[c, 0], paths[c, 1], qx, qy)


@ti.kernel
def jacobians(
    particles: f64_2, paths: f64_2, coef: f64_1, grids: f64_2, index: i32_3, meta: f64_2,
    scans: f64, mp: f64_1, far: f64_1, out: f64_4, serial: ti.template(),
):  # fmt: skip
    """∂Φ/∂p in the lab frame, out (C, N, 2, 2): J_lab = R J Rᵀ; `serial` as for
    `trajectories`."""
    ti.loop_config(serialize=serial)
    for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
        co, sn, qx, qy = _start(paths, particles, c, i)
        j = jacobian((coef, grids, index, meta), 0, scans, qx, qy, mp, far)
        rot = ti.Matrix([[co, -sn], [sn, co]], dt=f64)
        lab = rot @ j @ rot.transpose()
        for a in ti.static(range(2)):
            for b in ti.static(range(2)):
                out[c, i, a, b] = lab[a, b]


@ti.kernel
def program(
    particles: f64_3, paths: f64_3, which: i32_1, coef: f32_1, grids: f64_2, index: i32_3,
    meta: f64_2, scans: f64_1, mp: f64_1, far: f64_1, positions: f64_4, jac: f64_4,
    serial: ti.template(),
):  # fmt: skip
    """K segments in turn: trial t's particles (T, N, 2) through its paths (T, K, 3),
    segment k by map which[k] of the set; the positions after each, (T, K, N, 2), and
    each segment's ∂Φ/∂p in the lab frame, jac (T, K, N, 4) row-major."""
    ti.loop_config(serialize=serial)
    for t, i in ti.ndrange(particles.shape[0], particles.shape[1]):
        x = particles[t, i, 0]
        y = particles[t, i, 1]
        for k in range(paths.shape[1]):
            m = which[k]
            co = ti.cos(paths[t, k, 2])
            sn = ti.sin(paths[t, k, 2])
            qx, qy = to_path_frame(co, sn, paths[t, k, 0], paths[t, k, 1], x, y)
            j = jacobian((coef, grids, index, meta), m, scans[m], qx, qy, mp, far)
            qx, qy = apply((coef, grids, index, meta), m, scans[m], qx, qy, mp, far)
            x, y = to_lab_frame(co, sn, paths[t, k, 0], paths[t, k, 1], qx, qy)
            positions[t, k, i, 0] = x
            positions[t, k, i, 1] = y
            rot = ti.Matrix([[co, -sn], [sn, co]], dt=f64)
            lab = rot @ j @ rot.transpose()
            for a in ti.static(range(2)):
                for b in ti.static(range(2)):
                    jac[t, k, i, 2 * a + b] = lab[a, b]


@ti.func
def _repulsion(px: ti.template(), py: ti.template(), n_part, cd2, eps):
    """V_LJ of the positions (px, py)[:n_part]: Σ over pairs closer than 2d (cd2 = (2d)²)
    of 4ε ((2d/r)¹² − (2d/r)⁶); inf for coincident pairs."""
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
    return v


@ti.kernel
def score(
    particles: f64_2, paths: f64_2, order: i32_1, which: i32_1, targets: f64_2,
    coef: f32_1, grids: f64_2, index: i32_3, meta: f64_2, scans: f64_1,
    mp: f64_1, far: f64_1, tail: f64_2, weights: f64_1, capacity: ti.template(),
    sigma: f64_1,
):  # fmt: skip
    """σ = γ·L + δ·V_LJ per candidate c after Φ of map which[c] (paper eqs. 5–7), the
    candidates taken in the order `order` (a permutation of range(C): neighbours in it
    read neighbouring table cells; each σ lands at its own c).

    Map m's points with |q|² >= tail[m, 0] move by the closed-form far-field tail
    (`_far_tail`, within 0.002 nm) instead of a look-up. The coefficients are f32 (half
    the memory traffic of the look-ups; the sums and positions stay f64): their rounding
    moves a position by < 0.01 nm, far below the map's 1 nm. weights = [γ, δ, 2d, ε];
    targets[i] is particle i's (assigned) target. With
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
    for k in range(order.shape[0]):
        c = order[k]
        m = which[c]
        co, sn = path_rotation(paths, c)
        cx = paths[c, 0]
        cy = paths[c, 1]
        ss = 0.0
        px = ti.Vector.zero(f64, max(capacity, 1))
        py = ti.Vector.zero(f64, max(capacity, 1))
        for i in range(n_part):
            qx, qy = to_path_frame(co, sn, cx, cy, particles[i, 0], particles[i, 1])
            if qx * qx + qy * qy >= tail[m, 0]:
                qx, qy = far_tail(qx, qy, tail, m, ORDER_BY_RADIUS)
            else:
                qx, qy = apply((coef, grids, index, meta), m, scans[m], qx, qy, mp, far)
            lx, ly = to_lab_frame(co, sn, cx, cy, qx, qy)
            ex = lx - targets[i, 0]
            ey = ly - targets[i, 1]
            ss += ex * ex + ey * ey
            if ti.static(capacity > 0):
                px[i] = lx
                py[i] = ly
        s = gamma * ti.sqrt(ss / n_part)
        if ti.static(capacity > 0):
            s += delta * _repulsion(px, py, n_part, cd2, eps)
        sigma[c] = s


@ti.kernel
def tail_errors(points: f64_2, tail: f64_2, scans: i32, mp: f64_1, far: f64_1, out: f64_2):
    """|far tail − `scans` steps of the discrete far-field flow| [µm] at path-frame points
    (M, 2), for the tail row tail[0]: out (M, 3), up to the fourth, third and second
    order."""
    for p in range(points.shape[0]):
        x = points[p, 0]
        y = points[p, 1]
        for _ in range(scans):
            dx, dy = far_scan(x, y, mp, far)
            x += dx
            y += dy
        for k in ti.static(range(3)):
            tx, ty = far_tail(points[p, 0], points[p, 1], tail, 0, 4 - k)
            out[p, k] = ti.sqrt((tx - x) ** 2 + (ty - y) ** 2)
