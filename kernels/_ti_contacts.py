"""Taichi kernel of hard-sphere contacts: one Jacobi sweep of the Heyes–Melrose projection.

Only the kernel lives here (imported after `ti.init`); `_contacts.py` builds the cell
list and launches it. Every bead reads the old positions and writes its own new one, so a
sweep is deterministic and free of races: each overlapping pair (i, j), centres r apart
with r < s = R_i + R_j, moves i by w_i (s − r) along (x_i − x_j)/r, w_i = m_i / (m_i + m_j)
from the mobilities m (½ for equal ones, 0 for a bead stuck to the glass against a free
one, ½ again between two stuck ones). Neighbours come from a
cell list: cells of side `cell` ≥ the largest contact distance, beads sorted by cell
(`order`), `start[c]`/`count[c]` the range of cell c = cy · nx + cx.
"""

import taichi as ti

f64 = ti.f64
pos2 = ti.types.ndarray(dtype=f64, ndim=2)
vec1 = ti.types.ndarray(dtype=f64, ndim=1)
int1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
gap1 = ti.types.ndarray(dtype=f64, ndim=1)


@ti.kernel
def sweep(
    pos: pos2,
    radii: vec1,
    mobility: vec1,
    order: int1,
    start: int1,
    count: int1,
    cell_of: int1,
    nx: ti.i32,
    ny: ti.i32,
    out: pos2,
    worst: gap1,
):
    """One projection sweep: `out` = projected positions (N, 2) [µm]; `worst[i]` = the
    smallest surface gap r − R_i − R_j of bead i to any bead in the neighbouring cells
    before the sweep [µm] (negative: overlap; 1e30 when there is none)."""
    for i in range(pos.shape[0]):
        xi = pos[i, 0]
        yi = pos[i, 1]
        cx = cell_of[i] % nx
        cy = cell_of[i] // nx
        dx = 0.0
        dy = 0.0
        nearest = 1e30
        for a in range(-1, 2):
            for b in range(-1, 2):
                qx = cx + a
                qy = cy + b
                if 0 <= qx < nx and 0 <= qy < ny:
                    c = qy * nx + qx
                    for k in range(start[c], start[c] + count[c]):
                        j = order[k]
                        if j != i:
                            ex = xi - pos[j, 0]
                            ey = yi - pos[j, 1]
                            s = radii[i] + radii[j]
                            r2 = ex * ex + ey * ey
                            nearest = ti.min(nearest, ti.sqrt(r2) - s)
                            if r2 < s * s:
                                r = ti.sqrt(r2)
                                ux = 1.0
                                uy = 0.0
                                if r > 1e-12:
                                    ux = ex / r
                                    uy = ey / r
                                elif i < j:  # coincident centres: split along x
                                    ux = -1.0
                                overlap = s - r
                                w = 0.5
                                if mobility[i] + mobility[j] > 0.0:
                                    w = mobility[i] / (mobility[i] + mobility[j])
                                dx += w * overlap * ux
                                dy += w * overlap * uy
        out[i, 0] = xi + dx
        out[i, 1] = yi + dy
        worst[i] = nearest
