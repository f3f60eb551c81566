"""Mode "map": the whole step Φ_n tabulated once per (scan count, velocity factor), then one
look-up per candidate × particle.

Within a step the scan count n and the velocity factor v are fixed, and point particles
do not disturb the flow, so a full scan-by-scan step is one fixed map of the plane in the
path frame: Φ_n(q0) = q after n scans. Every candidate × particle is Φ_n at a rotated,
shifted point.

How Φ_n is built (`_squaring`): from the per-scan map Φ₁(q) = q + v d(q) (d from the
per-scan table), square it, Φ₂ₖ = Φₖ ∘ Φₖ, and reach any n through its binary digits,
Φₐ₊ᵦ = Φₐ ∘ Φᵦ. That is still every scan applied where it starts, in another order. The
squaring levels Φ_{2^k} are kept per v, so another n costs only its digit compositions.

How Φ is stored (path frame, µm): its displacement D(q) = Φ(q) − q, on y >= 0 only
(Φ(x, −y) is Φ(x, y) mirrored, exactly), as cubic B-splines on nested grids, finest first:

* a fine grid (`fine_spacing`) on x ∈ [−(l + 4.5a), l + 5.5a], y ≤ 5a (the path, the strip
  beyond its ends and the closed cell orbits near (0, ±7 µm) for the paper's l and a);
* the box |x|, |y| ≤ `box_half_width` (`coarse_spacing`), and an outer ring to
  `outer_half_width` (`outer_spacing`);
* patches of half, quarter, … spacing where an error estimate asks for them (see
  `_squaring`); beyond the outer ring, one RK4 step of the scan-averaged flow over n scans.

Maps are held in memory in an LRU bounded by bytes (`StepMapOptions.memory_limit_mb`,
shared by every model made by `FlowModel.with_velocity_factor`) and on disk (see
`StepMapOptions.cache_dir`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from tvflow.core import finite_real

from ._params import FlowParams


@dataclass(frozen=True)
class StepMapOptions:
    """How a step map is built and where it is cached.

    Attributes:
        coarse_spacing: node spacing of the box [µm].
        fine_spacing: node spacing of the fine grid around the path and the cells [µm].
        box_half_width: half-width of the box [µm] (at least the per-scan table's box
            plus 10 µm).
        outer_spacing: node spacing of the outer ring [µm].
        outer_half_width: half-width of the outer ring [µm]; beyond it, RK4.
        tolerance_nm: a composition's spline may miss its two-look-up value by this much
            at a cell centre before a finer patch covers the cell [nm].
        max_refinements: patches go down to fine_spacing / 2**max_refinements.
        memory_limit_mb: bound of the in-memory LRU of maps and squaring levels [MB].
        cache_dir: folder of the disk cache; None = `default_cache_dir()` (`_stepmap_disk`).
        disk_cache: read and write the disk cache.
        progress: report the builds' progress (`tvflow.kernels.set_progress_callback`).
    """

    coarse_spacing: float = 0.5
    fine_spacing: float = 0.1
    box_half_width: float = 60.0
    outer_spacing: float = 2.0
    outer_half_width: float = 160.0
    tolerance_nm: float = 0.05
    max_refinements: int = 3
    memory_limit_mb: float = 512.0
    cache_dir: str | None = None
    disk_cache: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        for name in (
            "coarse_spacing",
            "fine_spacing",
            "box_half_width",
            "outer_spacing",
            "outer_half_width",
            "tolerance_nm",
            "memory_limit_mb",
        ):
            finite_real(f"StepMapOptions.{name}", getattr(self, name), lo=0, lo_open=True)
        r = self.max_refinements
        if isinstance(r, bool) or not isinstance(r, int) or not 0 <= r <= 6:
            raise ValueError(
                f"StepMapOptions.max_refinements must be an integer in [0, 6], got {r!r}"
            )
        if self.fine_spacing > self.coarse_spacing:
            raise ValueError(
                f"StepMapOptions.fine_spacing ({self.fine_spacing}) must not exceed "
                f"coarse_spacing ({self.coarse_spacing})"
            )
        if self.coarse_spacing > self.outer_spacing:
            raise ValueError(
                f"StepMapOptions.coarse_spacing ({self.coarse_spacing}) must not exceed "
                f"outer_spacing ({self.outer_spacing})"
            )


@dataclass(frozen=True)
class MapConstants:
    """What the step-map build and look-ups need from the flow model (no model attributes).

    Attributes:
        table: the per-scan field's B-spline coefficients, f64 ti.ndarray (ny, nx, 2).
        table_geo: f64 ti.ndarray [X, Y, x_origin, y_origin, 1/h, a²] of that table.
        multipole: f64 ti.ndarray, the far-field series (see `_quadrature`).
        far: f64 ti.ndarray [a², Y, scale] for the RK4 far step.
        scale: −(C/4)·v, the per-scan displacement per unit ∫A²F.
        params: the flow's parameters (l, a, the amplitude, C and v shape Φ).
        table_spacing: node spacing of the per-scan table [µm].
        table_box: (X, Y) [µm], the per-scan table's half-widths.
        arch: where the kernels run.
    """

    table: object
    table_geo: object
    multipole: object
    far: object
    scale: float
    params: FlowParams
    table_spacing: float
    table_box: tuple[float, float]
    arch: str

    def field_doc(self) -> dict:
        """Everything about the flow that changes Φ (α, β, ΔT0 and v only through C·v)."""
        p = self.params
        doc = {name: getattr(p, name) for name in ("half_length", "heat_spot_radius", "amplitude")}
        doc["scale"] = p.displacement_prefactor * p.velocity_factor
        doc["table_spacing"] = self.table_spacing
        return doc


@dataclass
class StepMap:
    """Φ for one scan count: nested-grid spline coefficients, their layout and build facts.

    Attributes:
        scan_count: n.
        coefficients: B-spline coefficients of D = Φ − id, f64, shape (M,).
        grids: one row per grid, finest first, shape (G, 11) (columns in `_ti_stepmap`).
        index: int32 (ny, nx), the grid serving each index cell of the box.
        meta: [box half-width, 1/index cell, outer x, outer y, outer grid].
        info: build facts (build_s or loaded_s, nodes, patches, error estimate, ...).
    """

    scan_count: int
    coefficients: np.ndarray
    grids: np.ndarray
    index: np.ndarray
    meta: np.ndarray
    info: dict = field(default_factory=dict)
    _device: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def nbytes(self) -> int:
        """Host bytes (the device copy holds as many again)."""
        return int(
            self.coefficients.nbytes + self.grids.nbytes + self.index.nbytes + self.meta.nbytes
        )
