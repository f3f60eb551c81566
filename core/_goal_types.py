"""The shapes of goals beyond fixed targets: `Goal` (stages in order and protected zones),
`Stage`, `PairSet` and `Placement`. Each validates itself; `goal_from_dict`
(core/_goals.py) reads them from scenario keys and the bridge's ``targets`` message."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ._transport import TransportPath
from ._validate import finite_real, member
from ._zones import Zone

__all__ = [
    "BEAD_RADIUS_DEFAULT",
    "Goal",
    "PairSet",
    "Placement",
    "Stage",
]


class Placement(str, enum.Enum):
    """How a pattern may be placed (scenario ``[targets] placement``)."""

    FIXED = "fixed"
    """Where the layout puts it (the default)."""
    TRANSLATE = "translate"
    """Moved as a whole to where it fits the particles best."""
    RIGID = "rigid"
    """Moved and rotated as a whole (a proper rotation: no mirror images)."""


BEAD_RADIUS_DEFAULT = 1.5
"""[µm] A bead's radius where the sample does not say (3 µm polystyrene beads)."""


@dataclass(frozen=True, eq=False)
class PairSet:
    """Pairs of beads of a contact or apart objective.

    Attributes:
        pairs: bead index pairs, shape (P, 2), i ≠ j.
        distance: contact: the gap [µm] added to the sum of the radii (≥ 0);
            apart: `min_distance` [µm] (> 0).
        every: every pair of the run's beads (``all = true``); `pairs` is then empty.
    """

    pairs: np.ndarray
    distance: float = 0.0
    every: bool = False

    def pairs_for(self, count: int) -> np.ndarray:
        """The pairs among `count` beads, shape (P, 2)."""
        if self.every:
            i, j = np.triu_indices(count, k=1)
            return np.column_stack([i, j]).astype(np.int64)
        return self.pairs

    def __post_init__(self) -> None:
        p = np.array(self.pairs, dtype=np.int64).reshape(-1, 2)
        if np.any(p[:, 0] == p[:, 1]):
            i = int(p[np.flatnonzero(p[:, 0] == p[:, 1])[0], 0])
            raise ValueError(f"pairs: bead {i} is paired with itself")
        if np.any(p < 0):
            raise ValueError(f"pairs: bead indices must be >= 0, got {int(p.min())}")
        p.setflags(write=False)
        object.__setattr__(self, "pairs", p)


@dataclass(frozen=True, eq=False)
class Stage:
    """One target set of the run (a ``[[stages]]`` entry, or the scenario's own goal).

    Attributes:
        pattern: the layout's points [µm], shape (M, 2), for the beads no path or contact
            drives; None: those beads hold their positions.
        placement: a `Placement` value.
        anchor: the preferred centre of a placed pattern [µm] (2,); None: its layout's.
        anchor_weight: w ≥ 0, the pull of the centre towards the anchor.
        contact: the contact pairs (gap each).
        apart: the apart pairs (min_distance each): hard constraints.
        paths: the transport paths.
        hold_steps: steps the stage is held after it is reached.
        stop_rms: [µm] the RMS below which the stage counts as reached.
    """

    pattern: np.ndarray | None = None
    placement: str = Placement.FIXED.value
    anchor: tuple[float, float] | None = None
    anchor_weight: float = 0.0
    contact: tuple[PairSet, ...] = ()
    apart: tuple[PairSet, ...] = ()
    paths: tuple[TransportPath, ...] = ()
    hold_steps: int = 0
    stop_rms: float = 0.5

    def __post_init__(self) -> None:
        placement = member("placement", self.placement, Placement)
        object.__setattr__(self, "placement", placement.value)
        if self.pattern is not None:
            pts = np.array(self.pattern, dtype=np.float64).reshape(-1, 2)
            pts.setflags(write=False)
            object.__setattr__(self, "pattern", pts)
        weight = finite_real("anchor_weight", self.anchor_weight, lo=0)
        object.__setattr__(self, "anchor_weight", weight)

    def driven(self) -> set[int]:
        """Beads a path or a contact pair drives (not the pattern)."""
        out = {p.particle for p in self.paths}
        for c in self.contact:
            out.update(int(i) for i in c.pairs.ravel())
        return out

    def check(self, particle_count: int, where: str = "targets") -> None:
        """Raise a one-line ValueError naming the key for beads out of range, a bead on
        two paths, or a pattern of the wrong size."""
        n = particle_count
        for key, sets in (("objective.contact", self.contact), ("objective.apart", self.apart)):
            for s in sets:
                bad = s.pairs[(s.pairs >= n).any(axis=1)]
                if len(bad):
                    raise ValueError(
                        f"{key}.pairs: unknown bead {int(bad.max())} (beads are 0..{n - 1})"
                    )
        seen: set[int] = set()
        for p in self.paths:
            if not 0 <= p.particle < n:
                raise ValueError(
                    f"{where}.path.particle: unknown bead {p.particle} (beads are 0..{n - 1})"
                )
            if p.particle in seen:
                raise ValueError(f"{where}.path.particle: bead {p.particle} has two paths")
            seen.add(p.particle)
        free = n - len(self.driven())
        if self.pattern is not None and len(self.pattern) != free:
            raise ValueError(
                f"{where}: the layout has {len(self.pattern)} points for {free} beads "
                f"({n} beads, {n - free} driven by paths or contacts)"
            )
        if self.pattern is None and not (self.contact or self.apart or self.paths):
            raise ValueError(f"{where}: needs a layout, a path or a pair objective")


@dataclass(frozen=True, eq=False)
class Goal:
    """What a run steers to: stages in order, and the protected zones.

    Attributes:
        stages: at least one `Stage`.
        zones: the protected zones.
        radii: each bead's radius [µm], shape (N,), or one number for all.
        fixed_assignment: patterns are assigned by label (bead i → point i).
    """

    stages: tuple[Stage, ...]
    zones: tuple[Zone, ...] = ()
    radii: object = BEAD_RADIUS_DEFAULT
    fixed_assignment: bool = False

    def __post_init__(self) -> None:
        if not self.stages:
            raise ValueError("a goal needs at least one stage")

    def bead_radii(self, n: int) -> np.ndarray:
        """Each bead's radius [µm], shape (n,)."""
        return np.broadcast_to(np.asarray(self.radii, dtype=np.float64), (n,)).copy()

    def check(self, particle_count: int) -> None:
        """Validate every stage against the bead count (`check_zones` too); one-line
        ValueErrors naming the key."""
        for k, stage in enumerate(self.stages):
            stage.check(particle_count, self._where(k))
        self.check_zones()

    def _where(self, k: int) -> str:
        return "targets" if len(self.stages) == 1 else f"stages[{k}].targets"

    def check_zones(self) -> None:
        """No target of a fixed pattern within a bead radius of a zone, no path across a
        zone (needs no bead count)."""
        r = float(np.max(np.asarray(self.radii, dtype=np.float64)))
        for k, stage in enumerate(self.stages):
            where = self._where(k)
            for z, zone in enumerate(self.zones):
                if stage.pattern is not None and stage.placement == Placement.FIXED.value:
                    hit = np.flatnonzero(zone.distance(stage.pattern) < r)
                    if len(hit):
                        raise ValueError(
                            f"zones[{z}] overlaps {where} point {int(hit[0])} "
                            f"{stage.pattern[hit[0]].tolist()}"
                        )
                for p in stage.paths:
                    if p.crossing(zone):
                        raise ValueError(f"{where}.path of bead {p.particle} crosses zones[{z}]")
