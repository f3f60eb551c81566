"""Excluded volume: hard-sphere beads that cannot overlap, resolved within every chunk of scans.

A potential-free projection (Heyes & Melrose, J. Non-Newtonian Fluid Mech. 46, 1993):
after each chunk of scans, overlapping pairs are pushed apart along their line of centres
(half their overlap each for equal mobilities), in Gauss–Seidel sweeps over a Verlet list
built from a cell list, until no pair overlaps by more than `tolerance` of its contact
distance. Chunks are sized so that no pair closes by more than `approach` [µm] beyond its
gap within one (at 1.5 × its relative speed in the chunk before); a sampled frame falls
on a chunk's end, after its projection. The scans and the projections of a whole call run
in one serial Taichi launch (`_ti_contacts.make`): launched chunk by chunk from Python, a
step of 100 touching beads took 40 × the same step of points.

Everything is deterministic: the same positions give the same result, with no random
draws. Nothing initialises Taichi at import; a resolution runs on the arch the caller's
model started (the CPU when none was).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from tvflow.core import count, indices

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
    tolerance: float = 3e-3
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
    pos = as_points(positions, "positions")
    if len(pos) < 2:
        return pos.copy()
    return _launch(None, pos, np.zeros(3), 0, rule, 0)[0]


SKIN = 1.5
"""[µm] pairs closer than R_i + R_j + this are listed as neighbours (rebuilt whenever a
bead moved half of it); no bead can close on an unlisted one within a chunk."""

NEIGHBOURS = 64
"""Neighbours a bead lists at first (doubled, and the call run again, where one has more)."""


def advance_with_contacts(
    model, positions, path, scan_count: int, rule: ContactRule, *, record_every: int = 0
):
    """`scan_count` scans of `path` (3,) by the flow `model` (a `FlowModel`, or a
    `PinnedFlow` around one), contacts resolved within every chunk; returns the end
    positions (N, 2) [µm] and, with `record_every` = k ≥ 1, the frames every k scans
    (N, scan_count // k + 1, 2) (frame 0 the start), each after its chunk's projection."""
    pos = as_points(positions, "positions")
    n = count("scan_count", scan_count, lo=0)
    k = count("record_every", record_every, lo=0)
    row = np.asarray(path, dtype=np.float64).reshape(3)
    if len(pos) != len(rule.radii):
        raise ValueError(f"positions hold {len(pos)} beads, the rule {len(rule.radii)} radii")
    if len(pos) < 2:  # nothing to collide with
        return _alone(model, pos, row, n, k)
    done, pos, before = _free_stretch(model, pos, row, n, rule, k)
    if done == n and done > 0:  # no pair could touch: the points' run is the answer
        return (pos, before) if k else pos
    end, frames = _launch(model, pos, row, n - done, rule, k)
    if k and before is not None:
        frames = np.concatenate([before[:, :-1], frames], axis=1)
    return (end, frames) if k else end


PROBE = 32
"""Scans between the frames of a free run (`_free_stretch`) at most."""


def _free_stretch(model, pos: np.ndarray, row: np.ndarray, n: int, rule: ContactRule, k: int):
    """The scans from the start in which no pair can touch, run as points in parallel
    launches: (scans done, a multiple of k; positions (N, 2) then; their frames every k
    (N, done // k + 1, 2), or None when k = 0 or none were done).

    Where no pair is within R_i + R_j + `SKIN` at the start, the model runs windows of
    n/8 scans, then twice as many each time, recording every r ≤ `PROBE` scans (r divides
    k); the stretch ends at the first interval in which a pair comes within its contact
    distance plus 1.5 × the two beads' largest moves over an interval (`_first_touch`)."""
    from scipy.spatial import cKDTree

    radii = rule.radii
    pairs = cKDTree(pos).query_pairs(2.0 * float(radii.max()) + SKIN, output_type="ndarray")
    if n == 0 or (len(pairs) and (_pair_gaps(pos[None], radii, pairs) < SKIN).any()):
        return 0, pos, None
    r = max(d for d in range(1, PROBE + 1) if (k or PROBE) % d == 0)
    step = k or r  # windows of whole frames
    window = max(step, n // 8 // step * step)
    done, pieces = 0, list[np.ndarray]()
    while done < n:
        m = min(window, n - done)
        end, hist = model.trajectories(pos, row[None], scan_count=m, record_every=r)
        hist = np.concatenate([hist[0], end[0][:, None]], axis=1) if m % r else hist[0]
        f = _first_touch(hist, radii)
        got = m if f is None else min(m, f * r) // step * step
        first = 1 if pieces else 0
        pieces.append(hist[:, first : got // r + 1 : step // r])
        pos = end[0] if got == m else hist[:, got // r]
        done += got
        if f is not None:
            break
        window *= 2
    if not k or done == 0:
        return done, pos, None
    return done, pos, np.concatenate(pieces, axis=1)


def _pair_gaps(frames: np.ndarray, radii: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Surface gaps r_ij − R_i − R_j [µm] of `pairs` (P, 2) in frames (F, N, 2): (F, P)."""
    d = frames[:, pairs[:, 0]] - frames[:, pairs[:, 1]]
    return np.linalg.norm(d, axis=-1) - radii[pairs[:, 0]] - radii[pairs[:, 1]]


def _first_touch(hist: np.ndarray, radii: np.ndarray) -> int | None:
    """The first interval f of the frames (N, F, 2) in which a pair may touch (its gap at
    frame f ≤ 1.5 × the two beads' largest moves between frames), or None."""
    t = np.ascontiguousarray(np.moveaxis(hist, 2, 0))  # (2, N, F): fast reductions
    moves = np.hypot(*np.diff(t, axis=2)).max(axis=1)  # (N,)
    reach = radii + 1.5 * moves
    lo, hi = t.min(axis=2) - reach, t.max(axis=2) + reach  # (2, N) boxes
    near = ((lo[:, :, None] <= hi[:, None, :]) & (lo[:, None, :] <= hi[:, :, None])).all(axis=0)
    i, j = np.nonzero(np.triu(near, 1))
    if not len(i):
        return None
    gaps = np.hypot(*(t[:, i] - t[:, j])) - (radii[i] + radii[j])[:, None]  # (P, F)
    touch = gaps <= 1.5 * (moves[i] + moves[j])[:, None]
    frames = np.flatnonzero(touch.any(axis=0))
    return int(frames[0]) if len(frames) else None


def _alone(model, pos: np.ndarray, row: np.ndarray, n: int, k: int):
    """`advance_with_contacts` of fewer than two beads: the model's own trajectories."""
    if n == 0:
        return (pos.copy(), pos[:, None, :].copy()) if k else pos.copy()
    if not k:
        return model.trajectories(pos, row[None], scan_count=n)[0]
    end, hist = model.trajectories(pos, row[None], scan_count=n, record_every=k)
    return end[0], hist[0]


def _launch(model, pos: np.ndarray, path: np.ndarray, n: int, rule: ContactRule, k: int):
    """The contact kernel on `model`'s field (None: projection only, n = 0): the end
    positions (N, 2) and the frames (N, n // k + 1, 2) (None when k = 0)."""
    from ._runtime import init, running

    if running() is None:
        init("cpu")
    from . import _ti_contacts

    radii = rule.radii
    if len(pos) != len(radii):
        raise ValueError(f"positions hold {len(pos)} beads, the rule {len(radii)} radii")
    beads = len(pos)
    model, moving = _unpinned(model, beads)
    real, field = "f64", _NO_FIELD
    if model is not None:
        real, field = model.precision, model.field_kernel_args()
    limit = rule.tolerance * 2.0 * float(radii.min())
    settings = np.array([limit, rule.approach, SKIN, rule.max_sweeps], dtype=np.float64)
    cells = np.zeros(2 * (4 * beads + 64) + 2 * beads, dtype=np.int32)
    rec = np.zeros((beads, n // k + 1, 2) if k else (1, 1, 2))
    cap = min(beads - 1, NEIGHBOURS)
    while True:
        end = pos.copy()
        info = np.zeros(4, dtype=np.int32)
        work = np.zeros((beads, 7))
        nb = np.zeros((beads, cap + 1), dtype=np.int32)
        _ti_contacts.make(real)(
            end, path.reshape(1, 3), n, k, radii, _mobility(rule), moving, settings,
            *field, work, nb, cells, rec, info,
        )  # fmt: skip
        if info[0] == 0 or cap >= beads - 1:
            return end, (rec if k else None)
        cap = min(beads - 1, 2 * cap)


def _unpinned(model, beads: int) -> tuple:
    """(the `FlowModel` under `model`, (beads,) 1 for a bead the flow moves, 0 for one a
    `PinnedFlow` pins)."""
    from ._pinned import PinnedFlow

    moving = np.ones(beads)
    if isinstance(model, PinnedFlow):
        m = min(beads, len(model.pinned))
        moving[:m][model.pinned[:m]] = 0.0
        model = model.base
    return model, moving


def _no_field() -> tuple:
    """Placeholder field arguments for a projection without scans (table mode, f64)."""
    one = np.zeros(1)
    return (False, one, one, 1.0, np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(4),
            np.zeros((1, 1, 2)), 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0)  # fmt: skip


_NO_FIELD = _no_field()
