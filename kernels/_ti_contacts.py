"""Taichi kernel of hard-sphere contacts: scans and the Heyes–Melrose projection in one launch.

Only the kernel lives here (imported after `ti.init`); `_contacts.py` allocates its work
arrays and launches it. One launch runs a whole call, serially (one thread), in the path
frame (contacts do not depend on the frame):

1. project the start (below), record frame 0;
2. while scans remain: choose a chunk of m scans (`_chunk`), advance every bead m scans
   through the per-scan field (table or quadrature, `LANES` beads in lockstep), project,
   record a frame where one falls (chunks never straddle one).

Projection: Gauss–Seidel sweeps over the neighbour pairs, in a fixed order (so the result
is deterministic; a sweep skips the pairs of which neither bead moved since their last
check): an overlapping pair (i, j), centres r apart with r < s = R_i + R_j,
moves i by w_i (s − r) along (x_i − x_j)/r and j the other way by w_j (s − r),
w_i = m_i / (m_i + m_j) from the mobilities m (½ for equal ones, 0 for a bead stuck to the
glass against a free one, ½ again between two stuck ones); sweeps end once one finds no
overlap beyond `limit` [µm] (or after `max_sweeps`).

Neighbours: a Verlet list (pairs closer than R_i + R_j + skin, `nb[i] = [count, j...]`)
built from a cell list (cells of side ≥ 2 R_max + skin, beads sorted by cell), rebuilt
whenever a bead has moved more than skin/2 since the last build, so that no pair left out
of it can touch.

Chunks: m is the largest count (≤ 4 × the chunk before, ≤ the next frame) for which no
listed pair closes by more than `approach` beyond its gap, at 1.5 × its relative speed in
the chunk before, and no unlisted pair (gap ≥ skin − 2 × the largest move since the build)
at 1.5 × twice the largest bead speed; the first chunk is one scan.
"""

import functools

import taichi as ti

from ._ti_field import field_quadrature, field_table
from ._ti_flow import LANES
from ._ti_paths import into_path, out_of_path
from ._ti_types import f64_1, f64_2, f64_3, i32_1, ndarrays

f64 = ti.f64
i32_2 = ti.types.ndarray(dtype=ti.i32, ndim=2)
BIG = 1e300
T = ti.template()

# Columns of `work` (N, 7): path-frame position, position at the last build, last
# chunk's displacement by the flow, the projection sweep that last moved the bead.
QX, QY, BX, BY, DX, DY, STAMP = range(7)
# Entries of `rule` (4,) and `info` (4,).
LIMIT, APPROACH, SKIN, MAX_SWEEPS = range(4)
OVERFLOW, CHUNKS, SWEEPS, UNRESOLVED = range(4)


@ti.func
def _cell_grid(work: T, radii: T, skin, cells_max):
    """(lo_x, lo_y, cell side, nx, ny) of a grid over the beads with ≤ cells_max cells."""
    lx, ly, hx, hy, rmax = BIG, BIG, -BIG, -BIG, 0.0
    for i in range(work.shape[0]):
        lx = ti.min(lx, work[i, QX])
        ly = ti.min(ly, work[i, QY])
        hx = ti.max(hx, work[i, QX])
        hy = ti.max(hy, work[i, QY])
        rmax = ti.max(rmax, radii[i])
    side = 2.0 * rmax + skin
    nx = ti.cast((hx - lx) / side, ti.i32) + 1
    ny = ti.cast((hy - ly) / side, ti.i32) + 1
    while ti.cast(nx, f64) * ti.cast(ny, f64) > ti.cast(cells_max, f64):
        side *= 2.0
        nx = ti.cast((hx - lx) / side, ti.i32) + 1
        ny = ti.cast((hy - ly) / side, ti.i32) + 1
    return lx, ly, side, nx, ny


@ti.func
def _sort_cells(work: T, cells: T, lx, ly, side, nx, ny):
    """Counting sort into cells: cells = [count (C), start (C), order (N), cell_of (N)]
    with C = (len(cells) − 2N) / 2."""
    n = work.shape[0]
    cmax = (cells.shape[0] - 2 * n) // 2
    for c in range(nx * ny):
        cells[c] = 0
    for i in range(n):
        cx = ti.min(ti.cast((work[i, QX] - lx) / side, ti.i32), nx - 1)
        cy = ti.min(ti.cast((work[i, QY] - ly) / side, ti.i32), ny - 1)
        c = cy * nx + cx
        cells[2 * cmax + n + i] = c
        cells[c] += 1
    acc = 0
    for c in range(nx * ny):
        cells[cmax + c] = acc
        acc += cells[c]
        cells[c] = 0
    for i in range(n):
        c = cells[2 * cmax + n + i]
        cells[2 * cmax + cells[cmax + c] + cells[c]] = i
        cells[c] += 1


@ti.func
def _build(work: T, radii: T, nb: T, cells: T, skin):
    """The Verlet list `nb` from the current positions; returns 1 if a list overflowed."""
    n = work.shape[0]
    cap = nb.shape[1] - 1
    lx, ly, side, nx, ny = _cell_grid(work, radii, skin, (cells.shape[0] - 2 * n) // 2)
    _sort_cells(work, cells, lx, ly, side, nx, ny)
    cmax = (cells.shape[0] - 2 * n) // 2
    overflow = 0
    for i in range(n):
        nb[i, 0] = 0
        c = cells[2 * cmax + n + i]
        cx = c % nx
        cy = c // nx
        for a in range(-1, 2):
            for b in range(-1, 2):
                if 0 <= cx + a < nx and 0 <= cy + b < ny:
                    q = (cy + b) * nx + cx + a
                    for t in range(cells[cmax + q], cells[cmax + q] + cells[q]):
                        j = cells[2 * cmax + t]
                        ex = work[i, QX] - work[j, QX]
                        ey = work[i, QY] - work[j, QY]
                        reach = radii[i] + radii[j] + skin
                        if j != i and ex * ex + ey * ey < reach * reach:
                            if nb[i, 0] < cap:
                                nb[i, 0] += 1
                                nb[i, nb[i, 0]] = j
                            else:
                                overflow = 1
        work[i, BX] = work[i, QX]
        work[i, BY] = work[i, QY]
    return overflow


@ti.func
def _moved(work: T):
    """The largest distance a bead moved since the last build [µm]."""
    worst = 0.0
    for i in range(work.shape[0]):
        worst = ti.max(worst, _since_build(work, i))
    return worst


@ti.func
def _sweep(work: T, radii: T, mobility: T, nb: T, sweep):
    """Gauss–Seidel sweep number `sweep` over the listed pairs (i < j) with a bead that moved
    in this sweep or the one before (the others cannot have changed since their last
    check): (the largest overlap met, the largest move since the build of a bead it moved)
    [µm]."""
    worst = 0.0
    moved = 0.0
    for i in range(work.shape[0]):
        for t in range(nb[i, 0]):
            j = nb[i, t + 1]
            if j > i:
                if ti.max(work[i, STAMP], work[j, STAMP]) >= sweep - 1:
                    ex = work[i, QX] - work[j, QX]
                    ey = work[i, QY] - work[j, QY]
                    s = radii[i] + radii[j]
                    r2 = ex * ex + ey * ey
                    if r2 < s * s:
                        worst = ti.max(worst, _separate(work, mobility, i, j, ex, ey, s, r2))
                        work[i, STAMP] = sweep
                        work[j, STAMP] = sweep
                        moved = ti.max(moved, _since_build(work, i), _since_build(work, j))
    return worst, moved


@ti.func
def _separate(work: T, mobility: T, i, j, ex, ey, s, r2):
    """Push the overlapping pair (i, j) apart (offset ex, ey; contact distance s, r2 the
    squared distance); returns the overlap [µm]."""
    r = ti.sqrt(r2)
    ux, uy = -1.0, 0.0  # coincident centres: split along x
    if r > 1e-12:
        ux, uy = ex / r, ey / r
    overlap = s - r
    wi = 0.5
    if mobility[i] + mobility[j] > 0.0:
        wi = mobility[i] / (mobility[i] + mobility[j])
    work[i, QX] += wi * overlap * ux
    work[i, QY] += wi * overlap * uy
    work[j, QX] -= (1.0 - wi) * overlap * ux
    work[j, QY] -= (1.0 - wi) * overlap * uy
    return overlap


@ti.func
def _since_build(work: T, i):
    """How far bead i moved since the last build [µm]."""
    ex = work[i, QX] - work[i, BX]
    ey = work[i, QY] - work[i, BY]
    return ti.sqrt(ex * ex + ey * ey)


@ti.func
def _activate(work: T, sweep):
    """Every bead's pairs checked in sweep number `sweep` + 1."""
    for i in range(work.shape[0]):
        work[i, STAMP] = sweep


@ti.func
def _project(work: T, radii: T, mobility: T, nb: T, cells: T, rule: T, info: T):
    """Sweeps until none finds an overlap beyond rule[LIMIT], rebuilding the list whenever a
    bead moved more than skin/2 since the last build; counts in info."""
    skin = rule[SKIN]
    moved = _moved(work)
    if moved > 0.5 * skin:
        info[OVERFLOW] |= _build(work, radii, nb, cells, skin)
        moved = 0.0
    _activate(work, 0)
    done = 0
    sweeps = 0
    while done == 0:
        sweeps += 1
        worst, far = _sweep(work, radii, mobility, nb, sweeps)
        moved = ti.max(moved, far)
        if moved > 0.5 * skin:
            info[OVERFLOW] |= _build(work, radii, nb, cells, skin)
            _activate(work, sweeps)
            moved = 0.0
        elif worst <= rule[LIMIT]:
            done = 1
        if sweeps >= ti.cast(rule[MAX_SWEEPS], ti.i32) and done == 0:
            info[UNRESOLVED] += 1
            done = 1
    info[SWEEPS] += sweeps


@ti.func
def _chunk(work: T, radii: T, nb: T, rule: T, last, left):
    """Scans of the next chunk (see the module docstring); `last` the chunk before's."""
    n = work.shape[0]
    room = ti.cast(ti.min(left, 4 * last), f64)
    far = rule[SKIN] - 2.0 * _moved(work)
    fastest = 0.0
    for i in range(n):
        fastest = ti.max(fastest, ti.sqrt(work[i, DX] ** 2 + work[i, DY] ** 2))
        for t in range(nb[i, 0]):
            j = nb[i, t + 1]
            if j > i:
                rx = work[i, DX] - work[j, DX]
                ry = work[i, DY] - work[j, DY]
                w = 1.5 * ti.sqrt(rx * rx + ry * ry) / last
                if w > 0.0:
                    ex = work[i, QX] - work[j, QX]
                    ey = work[i, QY] - work[j, QY]
                    gap = ti.max(ti.sqrt(ex * ex + ey * ey) - radii[i] - radii[j], 0.0)
                    room = ti.min(room, (gap + rule[APPROACH]) / w)
    if fastest > 0.0:
        room = ti.min(room, (ti.max(far, 0.0) + rule[APPROACH]) / (3.0 * fastest / last))
    return ti.max(1, ti.cast(room, ti.i32))


@ti.func
def _record(work: T, path: T, rec: T, r):
    for i in range(work.shape[0]):
        rec[i, r, 0], rec[i, r, 1] = out_of_path(path, 0, work[i, QX], work[i, QY])


@functools.cache
def make(real_name: str):
    """The kernel `advance` whose field arithmetic runs in `real_name` ("f64" or "f32")."""
    real = ti.f64 if real_name == "f64" else ti.f32
    nd1, nd2, nd3, _ = ndarrays(real)

    @ti.func
    def _flow(work: T, moving: T, m, exact: T, tau: T, w: T, inv_a2, coef_h: T, coef_q: T,
              mp: T, tab: T, geo, scale):  # fmt: skip
        """Every bead m scans on; work[DX, DY] = its displacement (0 for pinned beads)."""
        n = work.shape[0]
        for blk in range((n + LANES - 1) // LANES):
            qx = ti.Vector([0.0] * LANES, dt=f64)
            qy = ti.Vector([0.0] * LANES, dt=f64)
            for L in ti.static(range(LANES)):
                i = ti.min(blk * LANES + L, n - 1)
                qx[L], qy[L] = work[i, QX], work[i, QY]
            for _ in range(m):
                for L in ti.static(range(LANES)):
                    x, y = ti.cast(qx[L], real), ti.cast(qy[L], real)
                    fr, fi = real(0.0), real(0.0)
                    if ti.static(exact):
                        box = ti.Vector([inv_a2, geo[0], geo[1]])
                        fr, fi = field_quadrature(x, y, tau, w, coef_h, coef_q, mp, box, real)
                    else:
                        fr, fi = field_table(x, y, tab, mp, geo, real)
                    qx[L] += scale * ti.cast(fr, f64)
                    qy[L] += scale * ti.cast(fi, f64)
            for L in ti.static(range(LANES)):
                i = blk * LANES + L
                if i < n:
                    work[i, DX] = moving[i] * (qx[L] - work[i, QX])
                    work[i, DY] = moving[i] * (qy[L] - work[i, QY])
                    work[i, QX] += work[i, DX]
                    work[i, QY] += work[i, DY]

    @ti.kernel
    def advance(
        pos: f64_2, path: f64_2, scan_count: ti.i32, record_every: ti.i32, radii: f64_1,
        mobility: f64_1, moving: f64_1, rule: f64_1, exact: T, tau: nd1, w: nd1,
        inv_a2: real, coef_h: nd2, coef_q: nd2, mp: nd1, tab: nd3, x_half: real,
        y_half: real, x_origin: real, y_origin: real, inv_h: real, a2: real, scale: f64,
        work: f64_2, nb: i32_2, cells: i32_1, rec: f64_3, info: i32_1,
    ):  # fmt: skip
        """`scan_count` scans of path (1, 3) from the lab positions `pos` (N, 2) [µm],
        contacts resolved in every chunk; `pos` becomes the end positions, rec[:, r] the
        frame after r · record_every scans (record_every = 0: none)."""
        ti.loop_config(serialize=True)
        for _ in range(1):
            n = pos.shape[0]
            for i in range(n):
                work[i, QX], work[i, QY] = into_path(path, 0, pos[i, 0], pos[i, 1])
            info[OVERFLOW] |= _build(work, radii, nb, cells, rule[SKIN])
            _project(work, radii, mobility, nb, cells, rule, info)
            if record_every > 0:
                _record(work, path, rec, 0)
            geo = ti.Vector([x_half, y_half, x_origin, y_origin, inv_h, a2])
            done, last = 0, 0
            while done < scan_count:
                left = scan_count - done
                if record_every > 0:
                    left = ti.min(left, record_every - done % record_every)
                m = 1
                if last > 0:
                    m = ti.min(_chunk(work, radii, nb, rule, last, left), left)
                _flow(work, moving, m, exact, tau, w, inv_a2, coef_h, coef_q, mp, tab, geo, scale)
                _project(work, radii, mobility, nb, cells, rule, info)
                done += m
                last = m
                info[CHUNKS] += 1
                if record_every > 0 and done % record_every == 0:
                    _record(work, path, rec, done // record_every)
            for i in range(n):
                pos[i, 0], pos[i, 1] = out_of_path(path, 0, work[i, QX], work[i, QY])

    return advance
