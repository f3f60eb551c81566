"""Taichi device functions of the per-scan field ∫A²F: quadrature, table, multipole, RK4.

Notation (path frame, µm): the spot moves along +x over τ ∈ [−l, l]; ξ = x − τ,
s = (ξ² + y²)/a². The integrand of one scan is
    F(ξ, y) = g(s) (ξ + i y)² / a² + h(s)
and ΔX_x + i ΔX_y = −(C/4) v Σ_j w_j A(τ_j)² F(x − τ_j, y).

Every function takes the floating-point type of its arithmetic as its last argument `dt`
(ti.f64 or ti.f32, a template), except the far-field step `far_step` (f64 only).
"""

import taichi as ti

from ._far_tail import ORDER_BY_RADIUS, TAIL_FIRST, TAIL_TERMS
from ._quadrature import S_MAX, TAYLOR_DEGREE
from ._ti_spline import sample_table

f64 = ti.f64


@ti.func
def integrand(xi, y, inv_a2, coef_h: ti.template(), coef_q: ti.template(), dt: ti.template()):
    """F(ξ, y) as (Re, Im), from the Taylor tables of h and q (coef_h, coef_q: (S_MAX,
    TAYLOR_DEGREE + 1)); inv_a2 = 1/a² [1/µm²]."""
    s = (xi * xi + y * y) * inv_a2
    fr = dt(0.0)
    fi = dt(0.0)
    if s < S_MAX:
        i = ti.cast(s, ti.i32)
        t = s - ti.cast(i, dt) - dt(0.5)
        hv = coef_h[i, TAYLOR_DEGREE]
        qv = coef_q[i, TAYLOR_DEGREE]
        for k in ti.static(range(TAYLOR_DEGREE - 1, -1, -1)):
            hv = hv * t + coef_h[i, k]
            qv = qv * t + coef_q[i, k]
        g = qv * qv * inv_a2
        fr = g * (xi * xi - y * y) + hv
        fi = g * dt(2.0) * xi * y
    else:
        # Far form: g = 1/s², h = 0, so F = a² (ξ + i y)² / r⁴ = a² / (ξ − i y)².
        r2 = xi * xi + y * y
        k2 = dt(1.0) / (r2 * r2 * inv_a2)
        fr = k2 * (xi * xi - y * y)
        fi = k2 * dt(2.0) * xi * y
    return fr, fi


@ti.func
def field_far(x, y, mp: ti.template(), a2, y_half, dt: ti.template()):
    """∫A²F at (x, y) from the multipole series mp; a2 = a², y_half: the table's Y [µm]."""
    # ∫ A²/(w − τ)² dτ = (1/l²) Σ_j b'_j z^{j+1}, w = x − i y, z = l²/w² (|z| < 1/6).
    # mp = [n(Y), n(2Y), n(4Y), l², b'_0, b'_1, ...]: the term counts that reach
    # 1e-15 for |w| >= Y, 2Y and 4Y (Y: the table box's half-height), then b'_j.
    r2 = x * x + y * y
    n = ti.cast(mp[0], ti.i32)
    if r2 > dt(16.0) * y_half * y_half:
        n = ti.cast(mp[2], ti.i32)
    elif r2 > dt(4.0) * y_half * y_half:
        n = ti.cast(mp[1], ti.i32)
    l2 = mp[3]
    inv = l2 / (r2 * r2)
    zr = (x * x - y * y) * inv
    zi = dt(2.0) * x * y * inv
    ar = mp[3 + n]
    ai = dt(0.0)
    for jj in range(n - 1):
        j = n - 2 - jj
        ar, ai = ar * zr - ai * zi + mp[4 + j], ar * zi + ai * zr
    k = a2 / l2
    return k * (ar * zr - ai * zi), k * (ar * zi + ai * zr)


@ti.func
def field_quadrature(
    x,
    y,
    tau: ti.template(),
    w: ti.template(),
    coef_h: ti.template(),
    coef_q: ti.template(),
    mp: ti.template(),
    box,
    dt: ti.template(),
):
    """∫A²F at (x, y): Gauss–Legendre quadrature (nodes τ, weights w along the path, (J,))
    in the near-field box |x| < X, |y| < Y, the multipole series beyond it.

    box = [1/a², X, Y] [1/µm², µm, µm]; an infinite X, Y makes the quadrature apply everywhere.
    """
    # Outside the box the integrand has no exponential part left (s > 64 on the whole
    # path) and its integral is the multipole series.
    inv_a2 = box[0]
    fr = dt(0.0)
    fi = dt(0.0)
    if ti.abs(x) < box[1] and ti.abs(y) < box[2]:
        for j in range(tau.shape[0]):
            gr, gi = integrand(x - tau[j], y, inv_a2, coef_h, coef_q, dt)
            fr += w[j] * gr
            fi += w[j] * gi
    else:
        fr, fi = field_far(x, y, mp, dt(1.0) / inv_a2, box[2], dt)
    return fr, fi


@ti.func
def field_table(x, y, tab: ti.template(), mp: ti.template(), geo, dt: ti.template()):
    """∫A²F at (x, y): the per-scan table's spline (ny, nx, 2) inside its box |x| < X,
    |y| < Y (mirrored for y < 0), the multipole series beyond it.

    geo = [X, Y, x_origin, y_origin, 1/h, a²] of the table [µm, µm, µm, µm, 1/µm, µm²].
    """
    fr = dt(0.0)
    fi = dt(0.0)
    ay = ti.abs(y)
    if ti.abs(x) < geo[0] and ay < geo[1]:
        fr, fi = sample_table(tab, 0, 0, (x - geo[2]) * geo[4], (ay - geo[3]) * geo[4], dt)
        if y < 0:
            fi = -fi
    else:
        fr, fi = field_far(x, y, mp, geo[5], geo[1], dt)
    return fr, fi


# -- the far field over many scans (the step maps' region beyond their grids), f64


@ti.func
def far_scan(qx, qy, mp: ti.template(), far: ti.template()):
    """The displacement [µm] of one scan at q beyond the near field, scale · ∫A²F."""
    fr, fi = field_far(qx, qy, mp, far[0], far[1], f64)
    return far[2] * fr, far[2] * fi


@ti.func
def far_step(qx, qy, steps, mp: ti.template(), far: ti.template()):
    """q [µm] after one RK4 step of the scan-averaged flow dq/dk = v ΔX(q) over k = 0 … steps
    (multipole series mp, far = [a², Y, scale], scale = −(C/4) v)."""
    k1x, k1y = far_scan(qx, qy, mp, far)
    k2x, k2y = far_scan(qx + 0.5 * steps * k1x, qy + 0.5 * steps * k1y, mp, far)
    k3x, k3y = far_scan(qx + 0.5 * steps * k2x, qy + 0.5 * steps * k2y, mp, far)
    k4x, k4y = far_scan(qx + steps * k3x, qy + steps * k3y, mp, far)
    return (
        qx + steps / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x),
        qy + steps / 6.0 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y),
    )


# -- the far field over many scans in closed form (`_far_tail`), f64


@ti.func
def _cmul(ar, ai, br, bi):
    return ar * br - ai * bi, ar * bi + ai * br


@ti.func
def far_tail(qx, qy, tail: ti.template(), m, order: ti.template()):
    """q [µm] after the scans of map m by the closed-form tail (row m of `tail`, layout
    in `_far_tail`): series in s = 1/w² give g_k = n S G^(k)(w), k = 0 … 3, and D their
    Taylor series in the scan count. No table is read. order: the highest order, 2, 3
    or 4, or ORDER_BY_RADIUS (the third where |q|² < tail[m, 2], the fourth where
    |q|² < tail[m, 1])."""
    terms = ti.static(TAIL_TERMS)
    r2 = qx * qx + qy * qy
    inv_r2 = 1.0 / r2
    ur = qx * inv_r2  # u = 1/w = q/|q|²
    ui = qy * inv_r2
    sr, si = _cmul(ur, ui, ur, ui)
    # Horner in s for P0 and P1, coefficients from TAIL_FIRST; P_k's term in D is
    # ~(|D|/r)^k smaller, so it keeps `terms` − k of its terms
    pr = ti.Vector([tail[m, TAIL_FIRST + k * terms + terms - 1 - k] for k in range(2)], dt=f64)
    pi = ti.Vector.zero(f64, 2)
    for jj in ti.static(range(terms - 1)):
        j = ti.static(terms - 2 - jj)
        for k in ti.static(range(2)):
            if ti.static(j < terms - 1 - k):
                pr[k], pi[k] = _cmul(pr[k], pi[k], sr, si)
                pr[k] += tail[m, TAIL_FIRST + k * terms + j]
    usr, usi = _cmul(ur, ui, sr, si)
    g0r, g0i = _cmul(sr, si, pr[0], pi[0])  # g0 = s P0
    g1r, g1i = _cmul(usr, usi, pr[1], pi[1])  # g1 = u s P1
    ar, ai = _cmul(g1r, g1i, g0r, -g0i)  # second order: g1 ḡ0
    dx = g0r + tail[m, 3] * ar
    dy = g0i + tail[m, 3] * ai
    g = (sr, si, usr, usi, g0r, g0i, g1r, g1i)
    if ti.static(order == 3 or order == 4):
        ex, ey = _higher_orders(tail, m, order, r2, *g)
        dx += ex
        dy += ey
    if ti.static(order == ORDER_BY_RADIUS):
        if r2 < tail[m, 2]:
            ex, ey = _higher_orders(tail, m, order, r2, *g)
            dx += ex
            dy += ey
    return qx + dx, qy + dy


@ti.func
def _higher_orders(
    tail: ti.template(), m, order: ti.template(), r2, sr, si, usr, usi, g0r, g0i, g1r, g1i
):
    """The third order c3a |g1|² g0 + c3b g2 ḡ0², g2 = s² P2, and the fourth (`order` 4,
    or ORDER_BY_RADIUS inside tail[m, 1])."""
    terms = ti.static(TAIL_TERMS)
    base = ti.static(TAIL_FIRST + 2 * terms)
    pr = tail[m, base + terms - 3]  # P2 keeps terms − 2 of its terms
    pi = 0.0
    for jj in ti.static(range(terms - 3)):
        pr, pi = _cmul(pr, pi, sr, si)
        pr += tail[m, base + terms - 4 - jj]
    s2r, s2i = _cmul(sr, si, sr, si)
    g2r, g2i = _cmul(s2r, s2i, pr, pi)  # g2 = s² P2
    m1 = g1r * g1r + g1i * g1i
    b0r, b0i = _cmul(g0r, -g0i, g0r, -g0i)
    br, bi = _cmul(g2r, g2i, b0r, b0i)
    dx = tail[m, 4] * m1 * g0r + tail[m, 5] * br
    dy = tail[m, 4] * m1 * g0i + tail[m, 5] * bi
    g = (sr, si, usr, usi, g0r, g0i, g1r, g1i, g2r, g2i, b0r, b0i)
    if ti.static(order == 4):
        ex, ey = _fourth_order(tail, m, *g)
        dx += ex
        dy += ey
    if ti.static(order == ORDER_BY_RADIUS):
        if r2 < tail[m, 1]:
            ex, ey = _fourth_order(tail, m, *g)
            dx += ex
            dy += ey
    return dx, dy


@ti.func
def _fourth_order(tail: ti.template(), m, sr, si, usr, usi, g0r, g0i, g1r, g1i, g2r, g2i, b0r, b0i):
    """c4 (g3 ḡ0³ + 3 g0 g2 ḡ0 ḡ1 + g0² g1 ḡ2 + g1² ḡ0 ḡ1), g3 = u s² P3 (b0 = ḡ0²)."""
    terms = ti.static(TAIL_TERMS)
    base = ti.static(TAIL_FIRST + 3 * terms)
    pr = tail[m, base + 1] * sr + tail[m, base]  # P3 keeps two terms
    pi = tail[m, base + 1] * si
    us2r, us2i = _cmul(usr, usi, sr, si)
    g3r, g3i = _cmul(us2r, us2i, pr, pi)
    e1r, e1i = _cmul(g3r, g3i, b0r, b0i)
    e1r, e1i = _cmul(e1r, e1i, g0r, -g0i)
    f0r, f0i = _cmul(g0r, -g0i, g1r, -g1i)  # ḡ0 ḡ1
    e2r, e2i = _cmul(g0r, g0i, g2r, g2i)
    e2r, e2i = _cmul(e2r, e2i, f0r, f0i)
    e3r, e3i = _cmul(g0r, g0i, g0r, g0i)
    e3r, e3i = _cmul(e3r, e3i, g1r, g1i)
    e3r, e3i = _cmul(e3r, e3i, g2r, -g2i)
    e4r, e4i = _cmul(g1r, g1i, g1r, g1i)
    e4r, e4i = _cmul(e4r, e4i, f0r, f0i)
    c4 = tail[m, 6]
    return c4 * (e1r + 3.0 * e2r + e3r + e4r), c4 * (e1i + 3.0 * e2i + e3i + e4i)
