"""Taichi kernels of the per-scan field and of full scan-by-scan trajectories.

Only kernels live here (imported after `ti.init`; the device functions are in `_ti_field`);
`_model.py` allocates the buffers and launches them. `make(real)` builds one set of kernels
per floating-point type of the field evaluation. Positions are always accumulated in f64:
3340 float32 increments would pick up nanometres of rounding.

Arguments shared by the kernels (path frame, µm):

* exact (quadrature): tau, w (J,) the path's nodes and weights; inv_a2 = 1/a²; coef_h,
  coef_q the Taylor tables of h and q; mp the multipole series; x_half, y_half the
  near-field box X, Y (see `_ti_field.field_quadrature`, which takes [1/a², X, Y]);
* table: tab (ny, nx, 2) the per-scan table's B-spline coefficients; mp; x_half, y_half,
  x_origin, y_origin, inv_h = 1/h, a2 = a² (see `_ti_field.field_table`, which takes them
  as one vector);
* scale = −(C/4) v, the per-scan displacement per unit ∫A²F;
* paths (C, 3) rows [cx, cy, θ], particles (N, 2) lab positions, out (C, N, 2), and rec
  (C, N, scan_count // record_every + 1, 2) the positions every `record_every` scans
  (record_every = 0: none).

The scalars travel as separate arguments and are gathered into vectors inside the loops:
that compiles to the same arithmetic, to the last bit, as before the device functions were
shared (a vector argument does not).
"""

import functools

import taichi as ti

from ._ti_field import field_quadrature, field_table
from ._ti_paths import into_path, out_of_path
from ._ti_types import f64_2, f64_3, f64_4, ndarrays

LANES = 8
"""Particles each thread advances in lockstep in table mode, to overlap their serial
dependency chains (X_{k+1} depends on X_k)."""

f64 = ti.f64


class _Kernels:
    def __init__(self, **kernels):
        self.__dict__.update(kernels)


@functools.cache
def make(real_name: str):
    """Kernels whose field arithmetic runs in `real_name` ("f64" or "f32"): the field at
    points (`field_exact_points`, `field_from_table`) and trajectories
    (`trajectories_exact`, `trajectories_table`)."""
    real = ti.f64 if real_name == "f64" else ti.f32
    return _Kernels(**_point_kernels(real), **_trajectory_kernels(real))


@ti.func
def _scaled(scale, fr, fi):
    """scale · (fr, fi), in f64."""
    return scale * ti.cast(fr, f64), scale * ti.cast(fi, f64)


@ti.func
def _chain(j, n_part):
    """(path c, particle i) of chain j = c · n_part + i."""
    c = j // n_part
    return c, j - c * n_part


@ti.func
def _record(rec: ti.template(), paths: ti.template(), c, i, r, qx, qy):
    """rec[c, i, r] = the lab position of path-frame q under path c."""
    rec[c, i, r, 0], rec[c, i, r, 1] = out_of_path(paths, c, qx, qy)


def _point_kernels(real) -> dict:
    """scale · ∫A²F at path-frame points (M, 2), by quadrature or from the table."""
    nd1, nd2, nd3, _ = ndarrays(real)

    @ti.kernel
    def field_exact_points(
        points: f64_2, tau: nd1, w: nd1, inv_a2: real, coef_h: nd2, coef_q: nd2, mp: nd1,
        x_half: real, y_half: real, scale: f64, out: f64_2,
    ):  # fmt: skip
        for m in range(points.shape[0]):
            x = ti.cast(points[m, 0], real)
            y = ti.cast(points[m, 1], real)
            box = ti.Vector([inv_a2, x_half, y_half])
            fr, fi = field_quadrature(x, y, tau, w, coef_h, coef_q, mp, box, real)
            out[m, 0], out[m, 1] = _scaled(scale, fr, fi)

    @ti.kernel
    def field_from_table(
        points: f64_2, tab: nd3, mp: nd1, x_half: real, y_half: real,
        x_origin: real, y_origin: real, inv_h: real, a2: real, scale: f64, out: f64_2,
    ):  # fmt: skip
        for m in range(points.shape[0]):
            x = ti.cast(points[m, 0], real)
            y = ti.cast(points[m, 1], real)
            geo = ti.Vector([x_half, y_half, x_origin, y_origin, inv_h, a2])
            fr, fi = field_table(x, y, tab, mp, geo, real)
            out[m, 0], out[m, 1] = _scaled(scale, fr, fi)

    return {"field_exact_points": field_exact_points, "field_from_table": field_from_table}


def _trajectory_kernels(real) -> dict:
    """Trajectories scan by scan: by quadrature, or on the table with `LANES` chains a thread."""
    nd1, nd2, nd3, _ = ndarrays(real)

    @ti.kernel
    def trajectories_exact(
        particles: f64_2, paths: f64_2, scan_count: ti.i32, record_every: ti.i32, tau: nd1,
        w: nd1, inv_a2: real, coef_h: nd2, coef_q: nd2, mp: nd1, x_half: real, y_half: real,
        scale: f64, out: f64_3, rec: f64_4,
    ):  # fmt: skip
        """Every scan evaluated by quadrature at the position where it starts."""
        for c, i in ti.ndrange(paths.shape[0], particles.shape[0]):
            qx, qy = into_path(paths, c, particles[i, 0], particles[i, 1])
            if record_every > 0:
                rec[c, i, 0, 0], rec[c, i, 0, 1] = particles[i, 0], particles[i, 1]
            for k in range(scan_count):
                box = ti.Vector([inv_a2, x_half, y_half])
                sr, si = field_quadrature(
                    ti.cast(qx, real), ti.cast(qy, real), tau, w, coef_h, coef_q, mp, box, real
                )
                dx, dy = _scaled(scale, sr, si)
                qx += dx
                qy += dy
                if record_every > 0 and (k + 1) % record_every == 0:
                    _record(rec, paths, c, i, (k + 1) // record_every, qx, qy)
            out[c, i, 0], out[c, i, 1] = out_of_path(paths, c, qx, qy)

    @ti.kernel
    def trajectories_table(
        particles: f64_2, paths: f64_2, scan_count: ti.i32, record_every: ti.i32,
        tab: nd3, mp: nd1, x_half: real, y_half: real, x_origin: real, y_origin: real,
        inv_h: real, a2: real, scale: f64, out: f64_3, rec: f64_4,
    ):  # fmt: skip
        """Scan by scan on the tabulated per-scan field, LANES chains (c, i) per thread."""
        n_part = particles.shape[0]
        total = paths.shape[0] * n_part
        for b in range((total + LANES - 1) // LANES):
            qx = ti.Vector([0.0] * LANES, dt=f64)
            qy = ti.Vector([0.0] * LANES, dt=f64)
            for L in ti.static(range(LANES)):
                c, i = _chain(ti.min(b * LANES + L, total - 1), n_part)
                qx[L], qy[L] = into_path(paths, c, particles[i, 0], particles[i, 1])
            for k in range(scan_count):
                for L in ti.static(range(LANES)):
                    geo = ti.Vector([x_half, y_half, x_origin, y_origin, inv_h, a2])
                    fr, fi = field_table(
                        ti.cast(qx[L], real), ti.cast(qy[L], real), tab, mp, geo, real
                    )
                    dx, dy = _scaled(scale, fr, fi)
                    qx[L] += dx
                    qy[L] += dy
                if record_every > 0 and (k + 1) % record_every == 0:
                    for L in ti.static(range(LANES)):
                        if b * LANES + L < total:
                            c, i = _chain(b * LANES + L, n_part)
                            _record(rec, paths, c, i, (k + 1) // record_every, qx[L], qy[L])
            for L in ti.static(range(LANES)):
                if b * LANES + L < total:
                    c, i = _chain(b * LANES + L, n_part)
                    out[c, i, 0], out[c, i, 1] = out_of_path(paths, c, qx[L], qy[L])
                    if record_every > 0:
                        rec[c, i, 0, 0], rec[c, i, 0, 1] = particles[i, 0], particles[i, 1]

    return {"trajectories_exact": trajectories_exact, "trajectories_table": trajectories_table}
