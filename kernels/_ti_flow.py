"""Taichi kernels of the per-scan field and of full scan-by-scan trajectories.

Only kernels and device functions live here (imported after `ti.init`); `_model.py`
allocates the buffers and launches them. `make(real)` builds one set of kernels per
floating-point type of the field evaluation. Positions are always accumulated in f64:
3340 float32 increments would pick up nanometres of rounding.

Notation (path frame, µm): the spot moves along +x over τ ∈ [−l, l]; ξ = x − τ,
s = (ξ² + y²)/a². The integrand of one scan is
    F(ξ, y) = g(s) (ξ + i y)² / a² + h(s)
and ΔX_x + i ΔX_y = −(C/4) v Σ_j w_j A(τ_j)² F(x − τ_j, y).
"""

import functools

import taichi as ti

from ._quadrature import S_MAX, TAYLOR_DEGREE

LANES = 8
"""Particles each thread advances in lockstep in table mode, to overlap their serial
dependency chains (X_{k+1} depends on X_k)."""

f64 = ti.f64


@functools.cache
def make(real_name: str):
    """Kernels whose field arithmetic runs in `real_name` ("f64" or "f32")."""
    real = ti.f64 if real_name == "f64" else ti.f32
    nd1 = ti.types.ndarray(dtype=real, ndim=1)
    nd2 = ti.types.ndarray(dtype=real, ndim=2)
    nd3 = ti.types.ndarray(dtype=real, ndim=3)
    pos2 = ti.types.ndarray(dtype=f64, ndim=2)
    pos3 = ti.types.ndarray(dtype=f64, ndim=3)
    pos4 = ti.types.ndarray(dtype=f64, ndim=4)

    @ti.func
    def integrand(xi, y, inv_a2, coef_h: ti.template(), coef_q: ti.template()):
        s = (xi * xi + y * y) * inv_a2
        fr = real(0.0)
        fi = real(0.0)
        if s < S_MAX:
            i = ti.cast(s, ti.i32)
            t = s - ti.cast(i, real) - real(0.5)
            hv = coef_h[i, TAYLOR_DEGREE]
            qv = coef_q[i, TAYLOR_DEGREE]
            for k in ti.static(range(TAYLOR_DEGREE - 1, -1, -1)):
                hv = hv * t + coef_h[i, k]
                qv = qv * t + coef_q[i, k]
            g = qv * qv * inv_a2
            fr = g * (xi * xi - y * y) + hv
            fi = g * real(2.0) * xi * y
        else:
            # Far form: g = 1/s², h = 0, so F = a² (ξ + i y)² / r⁴ = a² / (ξ − i y)².
            r2 = xi * xi + y * y
            k2 = real(1.0) / (r2 * r2 * inv_a2)
            fr = k2 * (xi * xi - y * y)
            fi = k2 * real(2.0) * xi * y
        return fr, fi

    @ti.func
    def field_exact(
        x,
        y,
        tau: ti.template(),
        w: ti.template(),
        inv_a2,
        coef_h: ti.template(),
        coef_q: ti.template(),
    ):
        sr = real(0.0)
        si = real(0.0)
        for j in range(tau.shape[0]):
            fr, fi = integrand(x - tau[j], y, inv_a2, coef_h, coef_q)
            sr += w[j] * fr
            si += w[j] * fi
        return sr, si

    @ti.func
    def field_far(x, y, mp: ti.template(), a2, y_half):
        # ∫ A²/(w − τ)² dτ = (1/l²) Σ_j b'_j z^{j+1}, w = x − i y, z = l²/w² (|z| < 1/6).
        # mp = [n(Y), n(2Y), n(4Y), l², b'_0, b'_1, ...]: the term counts that reach
        # 1e-15 for |w| >= Y, 2Y and 4Y (Y: the table box's half-height), then b'_j.
        r2 = x * x + y * y
        n = ti.cast(mp[0], ti.i32)
        if r2 > real(16.0) * y_half * y_half:
            n = ti.cast(mp[2], ti.i32)
        elif r2 > real(4.0) * y_half * y_half:
            n = ti.cast(mp[1], ti.i32)
        l2 = mp[3]
        inv = l2 / (r2 * r2)
        zr = (x * x - y * y) * inv
        zi = real(2.0) * x * y * inv
        ar = mp[3 + n]
        ai = real(0.0)
        for jj in range(n - 1):
            j = n - 2 - jj
            ar, ai = ar * zr - ai * zi + mp[4 + j], ar * zi + ai * zr
        k = a2 / l2
        return k * (ar * zr - ai * zi), k * (ar * zi + ai * zr)

    @ti.func
    def cubic_weights(f, dt: ti.template()):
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
    def bspline_sample(tab: ti.template(), x, y, x_origin, y_origin, inv_h, dt: ti.template()):
        """Cubic B-spline of the 2-component table `tab` (ny, nx, 2) at (x, y) [µm]."""
        ux = (x - x_origin) * inv_h
        uy = (y - y_origin) * inv_h
        ix = ti.cast(ti.floor(ux), ti.i32)
        iy = ti.cast(ti.floor(uy), ti.i32)
        wx = cubic_weights(ux - ti.cast(ix, dt), dt)
        wy = cubic_weights(uy - ti.cast(iy, dt), dt)
        fr = dt(0.0)
        fi = dt(0.0)
        for b in ti.static(range(4)):
            rr = dt(0.0)
            ri = dt(0.0)
            for c in ti.static(range(4)):
                rr += wx[c] * tab[iy - 1 + b, ix - 1 + c, 0]
                ri += wx[c] * tab[iy - 1 + b, ix - 1 + c, 1]
            fr += wy[b] * rr
            fi += wy[b] * ri
        return fr, fi

    @ti.func
    def bspline_gradient(tab: ti.template(), x, y, x_origin, y_origin, inv_h, dt: ti.template()):
        """∂/∂x and ∂/∂y of both components: returns (d0/dx, d0/dy, d1/dx, d1/dy)."""
        ux = (x - x_origin) * inv_h
        uy = (y - y_origin) * inv_h
        ix = ti.cast(ti.floor(ux), ti.i32)
        iy = ti.cast(ti.floor(uy), ti.i32)
        fx = ux - ti.cast(ix, dt)
        fy = uy - ti.cast(iy, dt)
        wx = cubic_weights(fx, dt)
        wy = cubic_weights(fy, dt)
        dx = cubic_weight_derivatives(fx, dt)
        dy = cubic_weight_derivatives(fy, dt)
        g = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=f64)
        for b in ti.static(range(4)):
            for c in ti.static(range(4)):
                v0 = tab[iy - 1 + b, ix - 1 + c, 0]
                v1 = tab[iy - 1 + b, ix - 1 + c, 1]
                g[0] += dx[c] * wy[b] * v0
                g[1] += wx[c] * dy[b] * v0
                g[2] += dx[c] * wy[b] * v1
                g[3] += wx[c] * dy[b] * v1
        return g * inv_h

    @ti.func
    def field_table(
        x,
        y,
        tab: ti.template(),
        mp: ti.template(),
        x_half,
        y_half,
        x_origin,
        y_origin,
        inv_h,
        a2,
    ):
        fr = real(0.0)
        fi = real(0.0)
        ay = ti.abs(y)
        if ti.abs(x) < x_half and ay < y_half:
            fr, fi = bspline_sample(tab, x, ay, x_origin, y_origin, inv_h, real)
            if y < 0:
                fi = -fi
        else:
            fr, fi = field_far(x, y, mp, a2, y_half)
        return fr, fi

    @ti.func
    def field_quadrature(
        x,
        y,
        tau: ti.template(),
        w: ti.template(),
        inv_a2,
        coef_h: ti.template(),
        coef_q: ti.template(),
        mp: ti.template(),
        x_half,
        y_half,
    ):
        # Quadrature in the near-field box; outside it the integrand has no exponential
        # part left (s > 64 on the whole path) and its integral is the multipole series.
        fr = real(0.0)
        fi = real(0.0)
        if ti.abs(x) < x_half and ti.abs(y) < y_half:
            fr, fi = field_exact(x, y, tau, w, inv_a2, coef_h, coef_q)
        else:
            fr, fi = field_far(x, y, mp, real(1.0) / inv_a2, y_half)
        return fr, fi

    @ti.kernel
    def field_from_table(
        points: pos2,
        tab: nd3,
        mp: nd1,
        x_half: real,
        y_half: real,
        x_origin: real,
        y_origin: real,
        inv_h: real,
        a2: real,
        scale: f64,
        out: pos2,
    ):
        for m in range(points.shape[0]):
            fr, fi = field_table(
                ti.cast(points[m, 0], real),
                ti.cast(points[m, 1], real),
                tab,
                mp,
                x_half,
                y_half,
                x_origin,
                y_origin,
                inv_h,
                a2,
            )
            out[m, 0] = scale * ti.cast(fr, f64)
            out[m, 1] = scale * ti.cast(fi, f64)

    @ti.func
    def to_path_frame(paths: ti.template(), c, px, py):
        co = ti.cos(paths[c, 2])
        sn = ti.sin(paths[c, 2])
        dx = px - paths[c, 0]
        dy = py - paths[c, 1]
        return co * dx + sn * dy, -sn * dx + co * dy

    @ti.func
    def to_lab(paths: ti.template(), c, qx, qy):
        co = ti.cos(paths[c, 2])
        sn = ti.sin(paths[c, 2])
        return paths[c, 0] + co * qx - sn * qy, paths[c, 1] + sn * qx + co * qy

    @ti.kernel
    def trajectories_exact(
        particles: pos2,
        paths: pos2,
        scan_count: ti.i32,
        record_every: ti.i32,
        tau: nd1,
        w: nd1,
        inv_a2: real,
        coef_h: nd2,
        coef_q: nd2,
        mp: nd1,
        x_half: real,
        y_half: real,
        scale: f64,
        out: pos3,
        rec: pos4,
    ):
        """Every scan evaluated by quadrature at the position where it starts."""
        for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
            qx, qy = to_path_frame(paths, c, particles[i, 0], particles[i, 1])
            if record_every > 0:
                rec[c, i, 0, 0], rec[c, i, 0, 1] = particles[i, 0], particles[i, 1]
            for k in range(scan_count):
                sr, si = field_quadrature(
                    ti.cast(qx, real),
                    ti.cast(qy, real),
                    tau,
                    w,
                    inv_a2,
                    coef_h,
                    coef_q,
                    mp,
                    x_half,
                    y_half,
                )
                qx += scale * ti.cast(sr, f64)
                qy += scale * ti.cast(si, f64)
                if record_every > 0 and (k + 1) % record_every == 0:
                    r = (k + 1) // record_every
                    rec[c, i, r, 0], rec[c, i, r, 1] = to_lab(paths, c, qx, qy)
            out[c, i, 0], out[c, i, 1] = to_lab(paths, c, qx, qy)

    @ti.kernel
    def trajectories_table(
        particles: pos2,
        paths: pos2,
        scan_count: ti.i32,
        record_every: ti.i32,
        tab: nd3,
        mp: nd1,
        x_half: real,
        y_half: real,
        x_origin: real,
        y_origin: real,
        inv_h: real,
        a2: real,
        scale: f64,
        out: pos3,
        rec: pos4,
    ):
        """Scan by scan on the tabulated per-scan field, LANES chains per thread."""
        n_part = particles.shape[0]
        total = paths.shape[0] * n_part
        blocks = (total + LANES - 1) // LANES
        for b in range(blocks):
            qx = ti.Vector([0.0] * LANES, dt=f64)
            qy = ti.Vector([0.0] * LANES, dt=f64)
            for L in ti.static(range(LANES)):
                j = ti.min(b * LANES + L, total - 1)
                c = j // n_part
                i = j - c * n_part
                qx[L], qy[L] = to_path_frame(paths, c, particles[i, 0], particles[i, 1])
            for k in range(scan_count):
                for L in ti.static(range(LANES)):
                    fr, fi = field_table(
                        ti.cast(qx[L], real),
                        ti.cast(qy[L], real),
                        tab,
                        mp,
                        x_half,
                        y_half,
                        x_origin,
                        y_origin,
                        inv_h,
                        a2,
                    )
                    qx[L] += scale * ti.cast(fr, f64)
                    qy[L] += scale * ti.cast(fi, f64)
                if record_every > 0 and (k + 1) % record_every == 0:
                    r = (k + 1) // record_every
                    for L in ti.static(range(LANES)):
                        j = b * LANES + L
                        if j < total:
                            c = j // n_part
                            i = j - c * n_part
                            rec[c, i, r, 0], rec[c, i, r, 1] = to_lab(paths, c, qx[L], qy[L])
            for L in ti.static(range(LANES)):
                j = b * LANES + L
                if j < total:
                    c = j // n_part
                    i = j - c * n_part
                    out[c, i, 0], out[c, i, 1] = to_lab(paths, c, qx[L], qy[L])
                    if record_every > 0:
                        rec[c, i, 0, 0], rec[c, i, 0, 1] = (particles[i, 0], particles[i, 1])

    @ti.kernel
    def field_exact_points(
        points: pos2,
        tau: nd1,
        w: nd1,
        inv_a2: real,
        coef_h: nd2,
        coef_q: nd2,
        mp: nd1,
        x_half: real,
        y_half: real,
        scale: f64,
        out: pos2,
    ):
        for m in range(points.shape[0]):
            sr, si = field_quadrature(
                ti.cast(points[m, 0], real),
                ti.cast(points[m, 1], real),
                tau,
                w,
                inv_a2,
                coef_h,
                coef_q,
                mp,
                x_half,
                y_half,
            )
            out[m, 0] = scale * ti.cast(sr, f64)
            out[m, 1] = scale * ti.cast(si, f64)

    # -- the far field over many scans (the step maps' region beyond their grids)

    @ti.func
    def far_field(qx, qy, mp: ti.template(), a2, y_half, scale):
        fr, fi = field_far(ti.cast(qx, real), ti.cast(qy, real), mp, a2, y_half)
        return scale * ti.cast(fr, f64), scale * ti.cast(fi, f64)

    @ti.func
    def far_step(qx, qy, steps, mp: ti.template(), a2, y_half, scale):
        # One RK4 step of the scan-averaged flow dq/dk = v ΔX(q) over k = 0 … n.
        k1x, k1y = far_field(qx, qy, mp, a2, y_half, scale)
        k2x, k2y = far_field(qx + 0.5 * steps * k1x, qy + 0.5 * steps * k1y, mp, a2, y_half, scale)
        k3x, k3y = far_field(qx + 0.5 * steps * k2x, qy + 0.5 * steps * k2y, mp, a2, y_half, scale)
        k4x, k4y = far_field(qx + steps * k3x, qy + steps * k3y, mp, a2, y_half, scale)
        return (
            qx + steps / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
            qy + steps / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
        )

    return _Kernels(
        # device functions the step-map kernels (`_ti_stepmap`) build on
        cubic_weights=cubic_weights,
        cubic_weight_derivatives=cubic_weight_derivatives,
        field_table=field_table,
        far_step=far_step,
        field_exact_points=field_exact_points,
        field_from_table=field_from_table,
        trajectories_exact=trajectories_exact,
        trajectories_table=trajectories_table,
    )


class _Kernels:
    def __init__(self, **kernels):
        self.__dict__.update(kernels)
