"""Taichi device functions: between the lab frame and a scan path's frame.

A path is a row [centre_x, centre_y, angle] [µm, µm, rad]; a lab point p has path-frame
coordinates q = R(−θ)(p − c), and p = c + R(θ) q.
"""

import taichi as ti


@ti.func
def to_path_frame(co, sn, cx, cy, x, y):
    """A lab point (x, y) [µm] in the frame of a path with centre (cx, cy) and angle
    (cos, sin) = (co, sn)."""
    dx = x - cx
    dy = y - cy
    return co * dx + sn * dy, -sn * dx + co * dy


@ti.func
def to_lab_frame(co, sn, cx, cy, qx, qy):
    """The inverse of `to_path_frame`."""
    return cx + co * qx - sn * qy, cy + sn * qx + co * qy


@ti.func
def path_rotation(paths: ti.template(), c):
    """(cos θ, sin θ) of path row c of `paths` (C, 3)."""
    return ti.cos(paths[c, 2]), ti.sin(paths[c, 2])


@ti.func
def into_path(paths: ti.template(), c, x, y):
    """`to_path_frame` for path row c of `paths` (C, 3)."""
    co, sn = path_rotation(paths, c)
    return to_path_frame(co, sn, paths[c, 0], paths[c, 1], x, y)


@ti.func
def out_of_path(paths: ti.template(), c, qx, qy):
    """`to_lab_frame` for path row c of `paths` (C, 3)."""
    co, sn = path_rotation(paths, c)
    return to_lab_frame(co, sn, paths[c, 0], paths[c, 1], qx, qy)
