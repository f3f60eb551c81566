"""Excluded volume: hard-sphere beads that cannot overlap, resolved between chunks of scans.

A potential-free projection (Heyes & Melrose, J. Non-Newtonian Fluid Mech. 46, 1993):
after each chunk of scans, overlapping pairs are pushed apart along their line of centres
by half their overlap each (equal mobilities), in Jacobi sweeps of a Taichi kernel over a
cell list (`_ti_contacts.sweep`), until no pair overlaps by more than `tolerance` of its
contact distance. Chunks are sized so that no bead can close on its nearest neighbour by
more than `approach` [µm] within one: a chunk holds at most min_i (gap_i + approach) /
(2 u_i) scans, gap_i being bead i's smallest surface gap (seen up to `GAP_REACH`) and u_i
a bound on its displacement per scan (1.5 × its own in the chunk before). Far from
contact, where no bead can reach its neighbour in several frame intervals (gap_i ≥ 2 u_i
× the span), one launch covers them all and records their frames; otherwise a sampled
frame falls on a chunk's end, after its projection.

Everything is deterministic: the same positions give the same result, with no random
draws. Nothing initialises Taichi at import; a resolution runs on the arch the caller's
model started (the CPU when none was).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import indices

from ._validate import as_points

PARTICLES_MAX = 1000
"""Most beads the contact solver takes (the scenario's particle cap)."""


@dataclass(frozen=True)
class ContactRule:
    """Hard-sphere beads.

    Attributes:
        radii: bead radii [µm], shape (N,), all > 0.
        tolerance: overlap left after resolution, as a fraction of the contact distance.
        approach: most two beads may approach each other within one chunk of scans [µm].
        max_sweeps: projection sweeps per resolution at most.
        fixed: bead indices the projection does not move (stuck to the glass): a free
            bead overlapping one moves by the whole overlap, two fixed ones by half each.
    """

    radii: np.ndarray
    tolerance: float = 1e-3
    approach: float = 0.15
    max_sweeps: int = 400
    fixed: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        r = np.array(self.radii, dtype=np.float64).reshape(-1)
        if not (np.isfinite(r).all() and (r > 0).all()):
            raise ValueError(f"radii must be finite and > 0 µm, got {r[:5]!r}...")
        if len(r) > PARTICLES_MAX:
            raise ValueError(f"contacts take at most {PARTICLES_MAX} beads, got {len(r)}")
        r.setflags(write=False)
        object.__setattr__(self, "radii", r)
        fixed = indices("ContactRule.fixed", self.fixed, size=len(r))
        object.__setattr__(self, "fixed", tuple(sorted(fixed)))
        for name in ("tolerance", "approach"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ContactRule.{name} must be > 0, got {v!r}")
            object.__setattr__(self, name, v)


def _mobility(rule: ContactRule) -> np.ndarray:
    """(N,) 1 for a free bead, 0 for a fixed one."""
    m = np.ones(len(rule.radii))
    m[list(rule.fixed)] = 0.0
    return m


def bead_radii(count: int, radius: float, sd: float, rng) -> np.ndarray:
    """Bead radii [µm], shape (count,): `radius`, or (sd > 0) normal(radius, sd) drawn
    from the numpy Generator `rng`, clipped to ±50 % of `radius`."""
    if sd == 0.0 or count == 0:
        return np.full(count, float(radius))
    return np.clip(rng.normal(radius, sd, count), 0.5 * radius, 1.5 * radius)


def resolve_contacts(positions, rule: ContactRule) -> np.ndarray:
    """Positions (N, 2) [µm] with every overlap projected away (to `rule.tolerance`)."""
    return _resolve(as_points(positions, "positions"), rule)[0]


GAP_REACH = 3.0
"""Surface gaps up to this [µm] are seen by the cell list (cells of 2 R_max + it)."""


def _resolve(positions: np.ndarray, rule: ContactRule) -> tuple[np.ndarray, np.ndarray]:
    """Resolved positions (N, 2) and each bead's smallest surface gap [µm] (N,), at most
    `GAP_REACH`. Runs on the running Taichi arch (the CPU when none was started)."""
    from ._runtime import init, running

    if running() is None:
        init("cpu")
    from . import _ti_contacts as k

    pos = np.ascontiguousarray(positions, dtype=np.float64)
    radii = rule.radii
    if len(pos) != len(radii):
        raise ValueError(f"positions hold {len(pos)} beads, the rule {len(radii)} radii")
    if len(pos) < 2:
        return pos.copy(), np.full(len(pos), GAP_REACH)
    out = np.empty_like(pos)
    gaps = np.zeros(len(pos))
    limit = -rule.tolerance * 2.0 * float(radii.min())
    cell = 2.0 * float(radii.max()) + GAP_REACH
    mobility = _mobility(rule)
    for _ in range(rule.max_sweeps):
        order, start, count, cell_of, nx, ny = _cells(pos, cell)
        k.sweep(pos, radii, mobility, order, start, count, cell_of, nx, ny, out, gaps)
        if float(gaps.min()) >= limit:
            return pos, np.minimum(gaps, GAP_REACH)  # the sweep found nothing to fix
        pos, out = out, pos
    return pos, np.minimum(gaps, GAP_REACH)


def _cells(pos: np.ndarray, cell: float):
    """A cell list of side `cell` [µm]: (order, start, count, cell_of, nx, ny), int32."""
    lo = pos.min(axis=0)
    ij = np.floor((pos - lo) / cell).astype(np.int64)
    nx, ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
    if nx * ny > 64 * len(pos):  # sparse beads over a wide field: hash by coarser cells
        scale = math.sqrt(nx * ny / (64 * len(pos)))
        return _cells(pos, cell * math.ceil(scale))
    cell_of = (ij[:, 1] * nx + ij[:, 0]).astype(np.int32)
    order = np.argsort(cell_of, kind="stable").astype(np.int32)
    count = np.bincount(cell_of, minlength=nx * ny).astype(np.int32)
    start = (np.cumsum(count) - count).astype(np.int32)
    return order, start, count, cell_of, nx, ny


def advance_with_contacts(
    model, positions, path, scan_count: int, rule: ContactRule, *, record_every: int = 0
):
    """`scan_count` scans of `path` (3,) by the flow `model` (a `FlowModel`), contacts
    resolved after every chunk; returns the end positions (N, 2) [µm] and, with
    `record_every` = k ≥ 1, the frames every k scans (N, scan_count // k + 1, 2) (frame 0
    the start), each after its chunk's projection."""
    pos, gap = _resolve(as_points(positions, "positions"), rule)
    frames = [pos] if record_every else []
    path_row = np.asarray(path, dtype=np.float64).reshape(1, 3)
    k = record_every
    done, speed = 0, np.zeros(len(pos))
    while done < scan_count:
        total = scan_count - done
        if done == 0:  # one scan first, to bound each bead's speed
            chunk = 1
        else:
            clear = int((np.maximum(gap, 0.0) / (2.0 * speed)).min())
            if k and done % k == 0 and min(clear, total) >= 2 * k:
                # No pair can touch for several frames: one launch, frames recorded in it.
                m = min(clear, total) // k * k
                end, hist = model.trajectories(pos, path_row, scan_count=m, record_every=k)
                moves = np.linalg.norm(np.diff(hist[0], axis=1), axis=2).max(axis=1)
                speed = np.maximum(1.5 * moves / k, 1e-9)
                pos, gap = _resolve(end[0], rule)
                frames += [hist[0][:, j] for j in range(1, m // k)] + [pos]
                done += m
                continue
            room = (np.maximum(gap, 0.0) + rule.approach) / (2.0 * speed)
            left = min(total, k - done % k) if k else total
            chunk = max(1, min(left, int(room.min())))
        new = model.trajectories(pos, path_row, scan_count=chunk)[0]
        speed = np.maximum(1.5 * np.linalg.norm(new - pos, axis=1) / chunk, 1e-9)
        pos, gap = _resolve(new, rule)
        done += chunk
        if k and done % k == 0:
            frames.append(pos)
    if record_every:
        return pos, np.stack(frames, axis=1)
    return pos
