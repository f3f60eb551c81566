"""`FlowModel`: the per-scan flow field and full trajectories, evaluated by Taichi kernels."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from tvflow.core import finite_real, member

from . import _quadrature as quad
from ._params import FlowParams
from ._runtime import init, to_device
from ._validate import as_map_counts, as_paths, as_points, as_positive_int, as_program

if TYPE_CHECKING:
    from ._stepmap import StepMapOptions
    from ._stepmap_cache import StepMapCache


class Precision(str, enum.Enum):
    """Floating-point type of the field arithmetic (positions always accumulate in f64)."""

    F64 = "f64"
    """Double precision (float64) everywhere: the reference."""
    F32 = "f32"
    """Single precision (float32) for the field arithmetic; positions stay float64."""


class Mode(str, enum.Enum):
    """How the per-scan displacement is evaluated inside the trajectory kernels."""

    EXACT = "exact"
    """Gauss–Legendre quadrature of the paper's eq. (1)–(2) at every scan."""
    TABLE = "table"
    """Cubic B-spline on a per-scan field precomputed by the exact kernel; multipole far field."""
    MAP = "map"
    """The whole step Φ tabulated once per scan count (see `tvflow.kernels.StepMap`)."""


@dataclass(frozen=True)
class _FieldTable:
    coefficients: object  # ti.ndarray (ny, nx, 2), B-spline coefficients of ∫A²F
    multipole: object  # ti.ndarray (J,), far-field coefficients b_j
    x_half: float
    y_half: float
    x_origin: float
    y_origin: float
    spacing: float
    nbytes: int


_PAD = 26  # nodes of padding beyond the box, for the prefilter's boundary


class FlowModel:
    """The thermoviscous flow of one scanned heat spot, and trajectories under it.

    Args:
        params: the physical parameters.
        arch: "cpu" (default) or "cuda". Initialises Taichi on first use; "cuda" raises
            where there is no CUDA device instead of falling back.
        precision: "f64" or "f32", the type of the field arithmetic. Positions are
            accumulated in f64 either way.
        mode: "exact", "table" or "map" (see `Mode`).
        table_spacing: node spacing [µm] of the per-scan table ("table" and "map" modes).
        map_options: `StepMapOptions` for "map" mode (node spacing, box, cache folder).

    Frames: paths are rows ``[centre_x, centre_y, angle]`` [µm, µm, rad]; the scan runs
    along (cos θ, sin θ) in the lab. A point p has path-frame coordinates
    q = R(−θ)(p − c).
    """

    def __init__(
        self,
        params: FlowParams,
        *,
        arch: str = "cpu",
        precision: str = "f64",
        mode: str = "exact",
        table_spacing: float = 0.1,
        map_options=None,
        _share: FlowModel | None = None,
    ) -> None:
        if not isinstance(params, FlowParams):
            raise ValueError(f"params must be a FlowParams, got {type(params).__name__}")
        self.params = params
        self.precision = member("precision", precision, Precision).value
        self.mode = member("mode", mode, Mode).value
        if not (isinstance(table_spacing, (int, float)) and 0 < table_spacing <= 1.0):
            raise ValueError(f"table_spacing must be in (0, 1] µm, got {table_spacing!r}")
        self.table_spacing = float(table_spacing)
        self.runtime = init(arch)
        self.arch = self.runtime.arch
        from . import _ti_flow

        self._k = _ti_flow.make(self.precision)
        self._k64 = _ti_flow.make("f64")
        self._real = np.float64 if self.precision == "f64" else np.float32
        p = params
        self._inv_a2 = 1.0 / p.heat_spot_radius**2
        self._a2 = p.heat_spot_radius**2
        self._scale = -0.25 * p.displacement_prefactor * p.velocity_factor
        coef_h, coef_q = quad.special_function_coefficients()
        tau, w = quad.path_nodes(p)
        self._coef = {
            r: (to_device(coef_h, r), to_device(coef_q, r), to_device(tau, r), to_device(w, r))
            for r in {np.float64, self._real}
        }
        x_half, y_half = quad.table_box(p)
        self._box = (x_half, y_half)
        mp = quad.multipole_coefficients(p)
        self._mp_host = mp
        self._mp = {r: to_device(mp, r) for r in {np.float64, self._real}}
        self._table: _FieldTable | None = None
        self._maps: StepMapCache | None = None
        self.map_options: StepMapOptions | None = None
        if self.mode == Mode.MAP.value:
            from ._stepmap import StepMapOptions
            from ._stepmap_cache import StepMapCache

            self.map_options = map_options if map_options is not None else StepMapOptions()
            shared = _share._maps if _share is not None else None
            self._maps = StepMapCache(
                self._map_constants(),
                self.map_options,
                store=shared.store if shared is not None else None,
            )
        elif map_options is not None:
            raise ValueError("map_options applies only to mode='map'")

    def with_velocity_factor(self, velocity_factor: float) -> FlowModel:
        """This model with another velocity factor v (online calibration).

        The new model shares everything that does not depend on v: the per-scan table, the
        Taichi runtime and kernels, and (mode "map") the in-memory cache of step maps and
        squaring levels, with its byte bound, and the disk cache. Its step maps are built
        for the new v on first use, by squaring: well under a second on 2 CPU cores after
        warm-up (n = 3340, v = 9), so a new v is usable within one feedback period.

        Args:
            velocity_factor: v > 0.
        """
        v = finite_real("velocity_factor", velocity_factor, lo=0.0, lo_open=True)
        params = replace(self.params, velocity_factor=float(v))
        return FlowModel(params, **self._settings(), _share=self)

    def _settings(self) -> dict:
        """The constructor's keyword arguments that made this model (all but `params`)."""
        names = ("arch", "precision", "mode", "table_spacing", "map_options")
        return {name: getattr(self, name) for name in names}

    def _map_constants(self):
        """The step map's constants: the f64 per-scan table and far-field numbers."""
        from ._stepmap import MapConstants

        t = _build_table(self, "f64")
        return MapConstants(
            table=t.coefficients,
            table_geo=to_device(self._table_geo(t), np.float64),
            multipole=self._mp[np.float64],
            far=to_device([self._a2, self._box[1], self._scale], np.float64),
            scale=self._scale,
            params=self.params,
            table_spacing=self.table_spacing,
            table_box=self._box,
            arch=self.arch,
        )

    # -- helpers ---------------------------------------------------------------------
    def _exact_args(self) -> tuple:
        """The quadrature kernels' constant arguments, in their order."""
        ch, cq, tau, w = self._coef[self._real]
        return (tau, w, self._inv_a2, ch, cq, self._mp[self._real], *self._box)

    def _table_args(self) -> tuple:
        """The table kernels' constant arguments, in their order."""
        t = self.field_table()
        return (t.coefficients, t.multipole, *self._table_geo(t))

    def _table_geo(self, t: _FieldTable) -> tuple[float, ...]:
        """[X, Y, x_origin, y_origin, 1/h, a²] of table t, as the kernels take it."""
        return (t.x_half, t.y_half, t.x_origin, t.y_origin, 1.0 / t.spacing, self._a2)

    def _field(self, points: np.ndarray, scale: float, *, exact: bool | None = None) -> np.ndarray:
        """scale · ∫A²F at path-frame points (M, 2), by quadrature or the table."""
        out = np.zeros_like(points)
        if len(points) == 0:
            return out
        use_exact = self.mode == Mode.EXACT.value if exact is None else exact
        if use_exact:
            self._k.field_exact_points(points, *self._exact_args(), scale, out)
        else:
            self._k.field_from_table(points, *self._table_args(), scale, out)
        return out

    def _field_f64_quadrature(self, points: np.ndarray) -> np.ndarray:
        """∫A²F at path-frame points by f64 quadrature everywhere (table nodes)."""
        _, _, tau, w = self._coef[np.float64]
        return self._nodes_f64(points, tau, w, 1.0)

    def _nodes_f64(self, points: np.ndarray, tau, w, scale: float) -> np.ndarray:
        """scale · Σ_j w_j F(x − τ_j, y) at path-frame points (M, 2), f64, no far-field
        shortcut (an unbounded box makes the quadrature apply everywhere)."""
        out = np.zeros_like(points)
        if len(points):
            ch, cq, _, _ = self._coef[np.float64]
            mp = self._mp[np.float64]
            self._k64.field_exact_points(
                points, tau, w, self._inv_a2, ch, cq, mp, math.inf, math.inf, scale, out
            )
        return out

    def field_table(self) -> _FieldTable:
        """The per-scan field on its grid, built on first use by the exact f64 kernel."""
        if self._table is None:
            self._table = _build_table(self, self.precision)
        return self._table

    # -- public API ------------------------------------------------------------------
    def velocity(self, points, t: float) -> np.ndarray:
        """Instantaneous u11 of paper eq. (2) at time t of one scan [µm/s], shape (M, 2).

        Args:
            points: path-frame positions [µm], shape (M, 2).
            t: time within the scan [s], −t0 ≤ t ≤ t0; the spot is at x = U t.

        This is u11 as written in eq. (2): multiply by (3/2) α β ΔT0² (and the velocity
        factor) for the fluid velocity.
        """
        pts = as_points(points, "points")
        t0 = self.params.half_period
        tol = t0 * (1 + 1e-12)
        t = finite_real("t (the time within the scan, ±t0)", t, lo=-tol, hi=tol, unit="s")
        U = self.params.scan_speed
        tau = np.array([U * t])
        a2 = quad.amplitude_squared(self.params, tau)
        return self._nodes_f64(
            pts, to_device(tau, np.float64), to_device(a2, np.float64), -0.25 * U
        )

    def scan_displacement(self, points) -> np.ndarray:
        """Net displacement of ONE scan times the velocity factor [µm], shape (M, 2).

        Args:
            points: path-frame positions [µm], shape (M, 2).
        """
        pts = as_points(points, "points")
        if self.mode == Mode.MAP.value:
            return self._field(pts, self._scale, exact=False)
        return self._field(pts, self._scale)

    def trajectories(self, particles, paths, *, scan_count: int, record_every: int | None = None):
        """Lab positions after `scan_count` scans of each candidate path, scan by scan.

        Args:
            particles: lab positions [µm], shape (N, 2).
            paths: candidate scan paths, rows [centre_x µm, centre_y µm, angle rad],
                shape (C, 3).
            scan_count: scans applied (>= 1), n = round(f · Δt).
            record_every: if given (k >= 1), also return the positions every k scans.

        Returns:
            Final positions [µm], shape (C, N, 2); with `record_every`, the tuple
            (final, history) where history has shape (C, N, scan_count // k + 1, 2) and
            history[:, :, 0] are the starting positions.
        """
        pts = as_points(particles, "particles")
        pth = as_paths(paths, "paths")
        n = as_positive_int(scan_count, "scan_count")
        k = 0 if record_every is None else as_positive_int(record_every, "record_every")
        if self.mode == Mode.MAP.value and k == 0:
            return self._require_map("trajectories").trajectories(pts, pth, n)
        return self.trajectories_scan_by_scan(pts, pth, n, k)

    def trajectories_scan_by_scan(self, pts, pth, n: int, k: int = 0, *, exact: bool | None = None):
        """Scan-by-scan trajectories (validated inputs); see `trajectories`."""
        C, N = len(pth), len(pts)
        out = np.zeros((C, N, 2))
        rec = np.zeros((C, N, n // k + 1, 2) if k else (1, 1, 1, 2))
        if C and N:
            use_exact = self.mode == Mode.EXACT.value if exact is None else exact
            if use_exact:
                self._k.trajectories_exact(
                    pts, pth, n, k, *self._exact_args(), self._scale, out, rec
                )
            else:
                self._k.trajectories_table(
                    pts, pth, n, k, *self._table_args(), self._scale, out, rec
                )
        if k:
            if (C and N == 0) or C == 0:
                rec = np.zeros((C, N, n // k + 1, 2))
            return out, rec
        return out

    def field_kernel_args(self) -> tuple:
        """The per-scan field as a kernel beside this module's takes it (the contact
        kernel, `tvflow.kernels.advance_with_contacts`): (exact, tau, w, 1/a², coef_h,
        coef_q, multipole, table, X, Y, x_origin, y_origin, 1/h, a², scale); mode "exact"
        evaluates by quadrature in the box [X, Y] (the table a placeholder), the others on
        the per-scan table."""
        tau, w, inv_a2, ch, cq, mp, x_half, y_half = self._exact_args()
        if self.mode == Mode.EXACT.value:
            tab = np.zeros((1, 1, 2), dtype=self._real)
            geo: tuple[float, ...] = (x_half, y_half, 0.0, 0.0, 1.0, self._a2)
        else:
            tab, mp, *rest = self._table_args()
            geo = tuple(rest)
        exact = self.mode == Mode.EXACT.value
        return (exact, tau, w, inv_a2, ch, cq, mp, tab, *geo, self._scale)

    def step_map(self, scan_count: int):
        """The tabulated step Φ for `scan_count` (mode "map"), built or loaded on first use."""
        return self._require_map("step_map").get(as_positive_int(scan_count, "scan_count"))

    def has_step_map(self, scan_count: int) -> bool:
        """Whether the step map for `scan_count` is in memory (mode "map"; other modes
        need none: True), so that using it builds nothing."""
        if self._maps is None:
            return True
        return self._maps.held(as_positive_int(scan_count, "scan_count"))

    def load_step_map(self, scan_count: int) -> bool:
        """The step map for `scan_count` into memory from the disk cache, where another
        process built it (mode "map"; True for other modes); False where it is in
        neither: it is never built here."""
        if self._maps is None:
            return True
        return self._maps.load(as_positive_int(scan_count, "scan_count"))

    def step_jacobian(self, particles, paths, *, scan_count: int) -> np.ndarray:
        """∂X_final/∂X_0 of one step, from the step map's spline, shape (C, N, 2, 2)."""
        maps = self._require_map("step_jacobian")
        pts = as_points(particles, "particles")
        pth = as_paths(paths, "paths")
        return maps.jacobian(pts, pth, as_positive_int(scan_count, "scan_count"))

    def compose(self, particles, paths, *, scan_count: int, repeats: int) -> np.ndarray:
        """Positions after `repeats` × `scan_count` scans by applying Φ repeatedly, (C, N, 2).

        For durations that are multiples of one step; each repeat is one look-up.
        """
        maps = self._require_map("compose")
        pts = as_points(particles, "particles")
        pth = as_paths(paths, "paths")
        n = as_positive_int(scan_count, "scan_count")
        return maps.trajectories(pts, pth, n, as_positive_int(repeats, "repeats"))

    def score_candidates(
        self,
        particles,
        paths,
        *,
        scan_counts,
        targets,
        rms_weight: float,
        repulsion_weight: float = 0.0,
        critical_distance: float = 8.8,
        well_depth: float = 1.0,
        far_tail: bool = True,
        map_counts=None,
    ):
        """σ = γ·L + δ·V_LJ of every candidate path, in one fused kernel (mode "map").

        Per candidate: Φ for its scan count at every particle, then the RMS distance L to
        the assigned targets and the Lennard-Jones repulsion V_LJ of the final positions
        (paper eqs. 5–7). No (C, N, 2) array is made; predict the chosen path's positions
        with `trajectories`.

        Args:
            particles: lab positions [µm], shape (N, 2).
            paths: candidate paths [cx µm, cy µm, θ rad], shape (C, 3).
            scan_counts: scans of every candidate (an int), or of each, int shape (C,).
            targets: particle i's (assigned) target [µm], shape (N, 2).
            rms_weight: γ [1/µm] (> 0).
            repulsion_weight: δ (>= 0); with δ > 0 at most `SCORE_PARTICLES_MAX` particles.
            critical_distance: 2d [µm], where V_LJ starts to act.
            well_depth: ε.
            far_tail: particles beyond `far_tail_radius` move by the closed-form far
                field (within 0.002 nm); False looks every one up in the tables.
            map_counts: the scan counts whose maps make up the kernel's set on the
                device, a superset of `scan_counts` (default: those of `scan_counts`). A
                caller that scores subsets of one dose ladder passes the whole ladder, so
                that one set, uploaded once, serves every call. The scores are the same.

        Returns:
            `CandidateScores`: σ per candidate (C,) and the index of the smallest.
        """
        from ._decide import score_candidates

        cache = self._require_map("score_candidates")
        pts = as_points(particles, "particles")
        pth = as_paths(paths, "paths")
        tgt = as_points(targets, "targets")
        counts = np.asarray(scan_counts)
        if counts.ndim == 0:
            counts = np.full(len(pth), as_positive_int(scan_counts, "scan_counts"))
        if (
            counts.shape != (len(pth),)
            or not np.issubdtype(counts.dtype, np.integer)
            or (len(counts) and counts.min() < 1)
        ):
            raise ValueError(
                f"scan_counts must be an integer >= 1 or one per path, shape ({len(pth)},), "
                f"got {scan_counts!r}"
            )
        return score_candidates(
            cache,
            pts,
            pth,
            counts,
            tgt,
            rms_weight=rms_weight,
            repulsion_weight=repulsion_weight,
            critical_distance=critical_distance,
            well_depth=well_depth,
            far_tail=bool(far_tail),
            map_counts=None if map_counts is None else as_map_counts(map_counts, counts),
        )

    def program(self, particles, paths, *, scan_counts, map_counts=None):
        """K segments in turn for each of T trials in one launch (mode "map"): trial t's
        particles (T, N, 2) [µm] through its paths (T, K, 3) [µm, µm, rad], segment k by
        Φ of scan_counts[k] (K,); `map_counts` as for `score_candidates`. Returns the
        positions after each segment (T, K, N, 2) [µm] and ∂X_k/∂X_{k−1} in the lab
        frame (T, K, N, 2, 2)."""
        pts, pth, counts = as_program(particles, paths, scan_counts)
        held = as_map_counts(counts if map_counts is None else map_counts, counts)
        return self._require_map("program").program(pts, pth, counts, held)

    def far_tail_radius(self, scan_count: int) -> float:
        """The distance [µm] from a path's centre beyond which `score_candidates` moves a
        particle by the closed-form far-field tail for `scan_count` scans instead of a
        table look-up (+inf: never); measured once per scan count (mode "map")."""
        cache = self._require_map("far_tail_radius")
        return math.sqrt(cache.tail_row(as_positive_int(scan_count, "scan_count"))[0])

    def _require_map(self, what: str) -> StepMapCache:
        if self._maps is None:
            raise ValueError(f"{what} needs mode='map', this model has mode={self.mode!r}")
        return self._maps

    def to_path_frame(self, points, path) -> np.ndarray:
        """q = R(−θ)(p − c) for one path [cx, cy, θ]; points (M, 2) -> (M, 2) [µm]."""
        p = as_points(points, "points")
        cx, cy, th = as_paths(np.reshape(path, (1, 3)), "path")[0]
        c, s = math.cos(th), math.sin(th)
        d = p - (cx, cy)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def __repr__(self) -> str:
        return (
            f"FlowModel(mode={self.mode!r}, precision={self.precision!r}, arch={self.arch!r}, "
            f"params={self.params})"
        )


_TABLES: dict[tuple, _FieldTable] = {}


def _build_table(model: FlowModel, precision: str) -> _FieldTable:
    """Cubic B-spline coefficients of ∫A²F on the near-field box (y >= 0 by symmetry),
    shared by every model of the same field shape, spacing, precision and arch."""
    p = model.params
    real = np.float64 if precision == "f64" else np.float32
    key = (p.field_key(), model.table_spacing, precision, model.arch)
    if key in _TABLES:
        return _TABLES[key]
    h = model.table_spacing
    x_half, y_half = quad.table_box(p)
    nx_half = math.ceil(x_half / h) + _PAD
    ny = math.ceil(y_half / h) + 2 * _PAD
    xs = (np.arange(2 * nx_half + 1) - nx_half) * h
    ys = (np.arange(ny) - _PAD) * h
    grid = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)
    from ._progress import Waiting

    with Waiting("tabulating the per-scan field (compiling its kernel on first use)"):
        values = model._field_f64_quadrature(np.ascontiguousarray(grid))
    values = values.reshape(len(ys), len(xs), 2)
    coef = quad.bspline_prefilter(quad.bspline_prefilter(values, 0), 1)
    table = _FieldTable(
        coefficients=to_device(coef, real),
        multipole=to_device(model._mp_host, real),
        x_half=x_half,
        y_half=y_half,
        x_origin=float(xs[0]),
        y_origin=float(ys[0]),
        spacing=h,
        nbytes=coef.size * np.dtype(real).itemsize,
    )
    _TABLES[key] = table
    return table
