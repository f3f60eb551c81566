"""Mode "map": the whole step Φ tabulated once per scan count, then one look-up per candidate.

Within a run the step's scan count n and the velocity factor v are fixed, and point
particles do not disturb the flow, so a full scan-by-scan step is one fixed map of the
plane in the path frame: Φ(q0) = q after n scans. Every candidate × particle is Φ at a
rotated, shifted point.

How Φ is stored (path frame, µm):

* Its displacement D(q) = Φ(q) − q on a box |x| < X, |y| < Y, as cubic B-spline
  coefficients on nodes of spacing `coarse_spacing`, plus a nested patch of spacing
  `fine_spacing` where the coarse spline misses `tolerance_nm` (the patch is the bounding
  box of the coarse cells that fail, found by testing every cell centre against the
  scan-by-scan map). Where that patch in turn misses the tolerance (tested at every other
  patch cell centre; this happens at large n·v, e.g. n = 6700 at v = 9), a finest patch
  of spacing `fine_spacing / 4` covers those cells. Only y >= 0 is stored: Φ(x, −y) is
  Φ(x, y) mirrored, exactly.
* An outer ring up to `outer_half_width`, where Φ is smooth on the scale of the distance
  to the path, on nodes of spacing `outer_spacing`.
* Beyond it, one RK4 step of the scan-averaged flow dq/dk = v ΔX(q) over n scans
  (about 0.001 nm from the discrete map at 60 µm, less farther out; Euler would be
  nanometres off).

Nodes are computed with the f64 table-mode kernel, scan by scan, data-parallel over
nodes. Maps are cached in memory and on disk (see `StepMapOptions.cache_dir`).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tvflow._validate import finite_real

from . import _quadrature as quad

FORMAT_VERSION = 3
_PAD = 12  # prefilter padding nodes: boundary influence 0.268^12 ≈ 1e-7 of a node value


def default_cache_dir() -> Path:
    """``$TVFLOW_CACHE_DIR/stepmaps`` if set, else ``~/.cache/tvflow/stepmaps``."""
    root = os.environ.get("TVFLOW_CACHE_DIR")
    base = Path(root) if root else Path.home() / ".cache" / "tvflow"
    return base / "stepmaps"


def clear_step_map_cache(cache_dir: str | os.PathLike | None = None) -> int:
    """Delete cached step maps; returns how many files were removed."""
    folder = Path(cache_dir) if cache_dir else default_cache_dir()
    removed = 0
    if folder.is_dir():
        for f in folder.glob("stepmap-*.npz"):
            f.unlink()
            removed += 1
    return removed


@dataclass(frozen=True)
class StepMapOptions:
    """How a step map is built and where it is cached.

    Attributes:
        coarse_spacing: node spacing of the whole box [µm].
        fine_spacing: node spacing of the nested patch [µm].
        box_half_width: X = Y, half-width of the tabulated box [µm] (at least the
            per-scan table's box plus 10 µm).
        outer_spacing: node spacing of the outer ring [µm].
        outer_half_width: half-width of the outer ring [µm]; beyond it, RK4.
        tolerance_nm: where the coarse spline misses the scan-by-scan map by more than
            this at a cell centre, the fine patch covers it [nm].
        cache_dir: folder of the disk cache; None = `default_cache_dir()`.
        disk_cache: read and write the disk cache.
        progress: print build progress to stderr.
    """

    coarse_spacing: float = 0.5
    fine_spacing: float = 0.1
    box_half_width: float = 60.0
    outer_spacing: float = 2.0
    outer_half_width: float = 160.0
    tolerance_nm: float = 0.1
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
        ):
            finite_real(f"StepMapOptions.{name}", getattr(self, name), lo=0, lo_open=True)
        if self.fine_spacing > self.coarse_spacing:
            raise ValueError(
                f"StepMapOptions.fine_spacing ({self.fine_spacing}) must not exceed "
                f"coarse_spacing ({self.coarse_spacing})"
            )


@dataclass
class StepMap:
    """Φ for one scan count: spline coefficients, geometry and build facts."""

    scan_count: int
    coarse: np.ndarray  # (ny, nx, 2) B-spline coefficients of D
    fine: np.ndarray  # (ny, nx, 2), or (4, 4, 2) zeros when no patch is needed
    outer: np.ndarray  # (ny, nx, 2), the outer ring's coefficients
    inner: np.ndarray  # (ny, nx, 2), the finest patch, or (4, 4, 2) zeros
    geo: np.ndarray  # see the layout in _ti_flow (map_level)
    info: dict = field(default_factory=dict)

    @property
    def nbytes(self) -> int:
        return self.coarse.nbytes + self.fine.nbytes + self.outer.nbytes + self.inner.nbytes


class StepMapCache:
    """The step maps of one `FlowModel`, by scan count."""

    def __init__(self, model, options: StepMapOptions) -> None:
        if not isinstance(options, StepMapOptions):
            raise ValueError(f"map_options must be a StepMapOptions, got {options!r}")
        self.model = model
        self.options = options
        self._maps: dict[int, StepMap] = {}
        self._device: dict[int, tuple] = {}
        self._builder = None

    # -- keys and disk -----------------------------------------------------------------
    def key(self, scan_count: int) -> str:
        """Digest of everything that changes Φ."""
        p = self.model.params
        o = self.options
        doc = {
            "format": FORMAT_VERSION,
            "half_length": p.half_length,
            "heat_spot_radius": p.heat_spot_radius,
            "amplitude": p.amplitude,
            # α, β, ΔT0 and v enter only through this product.
            "scale": p.displacement_prefactor * p.velocity_factor,
            "scan_count": scan_count,
            "coarse_spacing": o.coarse_spacing,
            "fine_spacing": o.fine_spacing,
            "box_half_width": o.box_half_width,
            "outer_spacing": o.outer_spacing,
            "outer_half_width": o.outer_half_width,
            "tolerance_nm": o.tolerance_nm,
            "table_spacing": self.model.table_spacing,
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]

    def path(self, scan_count: int) -> Path:
        folder = Path(self.options.cache_dir) if self.options.cache_dir else default_cache_dir()
        return folder / f"stepmap-{self.key(scan_count)}.npz"

    def _load(self, scan_count: int) -> StepMap | None:
        f = self.path(scan_count)
        if not (self.options.disk_cache and f.is_file()):
            return None
        try:
            with np.load(f, allow_pickle=False) as z:
                info = json.loads(str(z["info"]))
                return StepMap(
                    scan_count, z["coarse"], z["fine"], z["outer"], z["inner"], z["geo"], info
                )
        except (OSError, ValueError, KeyError):
            return None  # a damaged cache file is rebuilt

    def _save(self, m: StepMap) -> None:
        if not self.options.disk_cache:
            return
        f = self.path(m.scan_count)
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(
            tmp,
            coarse=m.coarse,
            fine=m.fine,
            outer=m.outer,
            inner=m.inner,
            geo=m.geo,
            info=json.dumps(m.info),
        )
        os.replace(tmp, f)

    # -- building ----------------------------------------------------------------------
    def get(self, scan_count: int) -> StepMap:
        """The map for `scan_count`, from memory, disk, or built now."""
        if scan_count not in self._maps:
            t0 = time.perf_counter()
            m = self._load(scan_count)
            if m is not None:
                m.info["loaded_s"] = time.perf_counter() - t0
            else:
                m = self._build(scan_count)
                self._save(m)
            self._maps[scan_count] = m
        return self._maps[scan_count]

    def _scan_by_scan(self):
        if self._builder is None:
            from ._model import FlowModel

            m = self.model
            self._builder = FlowModel(
                m.params, arch=m.arch, precision="f64", mode="table", table_spacing=m.table_spacing
            )
        return self._builder

    def _phi(self, nodes: np.ndarray, n: int, label: str, progress) -> np.ndarray:
        """Scan-by-scan Φ at path-frame nodes (M, 2), in chunks for progress."""
        b = self._scan_by_scan()
        origin = np.zeros((1, 3))
        out = np.empty_like(nodes)
        chunks = max(1, min(20, len(nodes) // 4096))
        edges = np.linspace(0, len(nodes), chunks + 1).astype(int)
        for k, (lo, hi) in enumerate(itertools.pairwise(edges)):
            out[lo:hi] = b.trajectories_scan_by_scan(np.ascontiguousarray(nodes[lo:hi]), origin, n)[
                0
            ]
            progress(label, (k + 1) / chunks)
        return out

    def _grid(self, x_lo, x_hi, y_hi, h, n, label, progress):
        """B-spline coefficients of D on [x_lo, x_hi] × [0, y_hi], padded."""
        nx = math.ceil((x_hi - x_lo) / h)
        ny = math.ceil(y_hi / h)
        xs = x_lo + (np.arange(nx + 1 + 2 * _PAD) - _PAD) * h
        ys = (np.arange(ny + 1 + 2 * _PAD) - _PAD) * h
        nodes = np.stack(np.meshgrid(xs, ys, indexing="xy"), axis=-1).reshape(-1, 2)
        d = self._phi(nodes, n, label, progress) - nodes
        d = d.reshape(len(ys), len(xs), 2)
        coef = quad.bspline_prefilter(quad.bspline_prefilter(d, 0), 1)
        return np.ascontiguousarray(coef), float(xs[0]), float(ys[0]), len(nodes)

    def _build(self, n: int) -> StepMap:
        o = self.options
        p = self.model.params
        t_start = time.perf_counter()
        progress = _Progress(n, p.velocity_factor, enabled=o.progress)
        x_tab, y_tab = quad.table_box(p)
        half = max(o.box_half_width, x_tab + 10.0, y_tab + 10.0)
        hc, hf, ho = o.coarse_spacing, o.fine_spacing, o.outer_spacing
        outer_half = max(o.outer_half_width, half + 4 * ho)
        outer, ox0, oy0, n_outer = self._grid(
            -outer_half, outer_half, outer_half, ho, n, "outer", progress
        )
        coarse, cx0, cy0, n_coarse = self._grid(-half, half, half, hc, n, "coarse", progress)
        no_patch = np.zeros((4, 4, 2))
        geo = np.array(
            [
                half,
                half,
                cx0,
                cy0,
                1.0 / hc,
                1.0,
                -1.0,
                -1.0,
                0.0,
                0.0,
                1.0,
                n,
                outer_half,
                outer_half,
                ox0,
                oy0,
                1.0 / ho,
                1.0,  # inner patch: empty until needed
                -1.0,
                -1.0,
                0.0,
                0.0,
                1.0,
            ],
            dtype=np.float64,
        )
        trial = StepMap(n, coarse, no_patch, outer, no_patch, geo)
        # Test every coarse cell centre against the scan-by-scan map.
        cxs = -half + (np.arange(math.ceil(2 * half / hc)) + 0.5) * hc
        cys = (np.arange(math.ceil(half / hc)) + 0.5) * hc
        centres = np.stack(np.meshgrid(cxs, cys, indexing="xy"), axis=-1).reshape(-1, 2)
        truth = self._phi(centres, n, "check", progress)
        err = np.linalg.norm(self._lookup(trial, centres) - truth, axis=1)
        bad = centres[err > o.tolerance_nm * 1e-3]
        n_fine = n_inner = 0
        fine = inner = no_patch
        worst_patch_nm = None
        if len(bad):
            margin = 2 * hc
            fx_lo = max(-half, bad[:, 0].min() - margin)
            fx_hi = min(half, bad[:, 0].max() + margin)
            fy_hi = min(half, bad[:, 1].max() + margin)
            fine, fx0, fy0, n_fine = self._grid(fx_lo, fx_hi, fy_hi, hf, n, "patch", progress)
            geo[5:11] = [fx_lo, fx_hi, fy_hi, fx0, fy0, 1.0 / hf]
            # Test every other patch cell centre; a finest patch covers the misses.
            pxs = np.arange(fx_lo + 0.5 * hf, fx_hi, 2 * hf)
            pys = np.arange(0.5 * hf, fy_hi, 2 * hf)
            pc = np.stack(np.meshgrid(pxs, pys, indexing="xy"), axis=-1).reshape(-1, 2)
            trial = StepMap(n, coarse, fine, outer, no_patch, geo)
            perr = np.linalg.norm(
                self._lookup(trial, pc) - self._phi(pc, n, "check", progress), axis=1
            )
            worst_patch_nm = float(perr.max() * 1e3)
            bad2 = pc[perr > o.tolerance_nm * 1e-3]
            if len(bad2):
                hi_ = hf / 4
                m2 = 2 * hf
                ix_lo = max(fx_lo, bad2[:, 0].min() - m2)
                ix_hi = min(fx_hi, bad2[:, 0].max() + m2)
                iy_hi = min(fy_hi, bad2[:, 1].max() + m2)
                inner, ix0, iy0, n_inner = self._grid(
                    ix_lo, ix_hi, iy_hi, hi_, n, "inner", progress
                )
                geo[17:23] = [ix_lo, ix_hi, iy_hi, ix0, iy0, 1.0 / hi_]
        elapsed = time.perf_counter() - t_start
        progress.done(elapsed)
        info = {
            "scan_count": n,
            "velocity_factor": p.velocity_factor,
            "box_half_width": half,
            "outer_half_width": outer_half,
            "outer_nodes": n_outer,
            "coarse_nodes": n_coarse,
            "fine_nodes": n_fine,
            "patch": [float(v) for v in geo[5:8]] if len(bad) else None,
            "inner_patch": [float(v) for v in geo[17:20]] if n_inner else None,
            "inner_nodes": n_inner,
            "worst_patch_error_nm": worst_patch_nm,
            "coarse_cells_over_tolerance": len(bad),
            "worst_coarse_error_nm": float(err.max() * 1e3),
            "build_s": elapsed,
            "particle_scan_updates": int(
                (n_outer + n_coarse + len(centres) + n_fine + n_inner) * n
            ),
            "arch": self.model.arch,
        }
        return StepMap(n, coarse, fine, outer, inner, geo, info)

    # -- evaluation --------------------------------------------------------------------
    def _kernel_args(self, m: StepMap) -> tuple:
        """The map's device arrays and the far-field constants, as the kernels take them."""
        key = m.scan_count
        if key not in self._device or self._device[key][0] is not m:
            nd = self.model._nd
            tables = tuple(nd(a, np.float64) for a in (m.coarse, m.fine, m.outer, m.inner, m.geo))
            self._device[key] = (m, tables)
        model = self.model
        return (
            *self._device[key][1],
            model._mp[model._real],
            model._a2,
            model._box[1],
            model._scale,
        )

    def _run(self, m: StepMap, particles, paths, repeats=1):
        out = np.empty((len(paths), len(particles), 2))
        if len(paths) and len(particles):
            self.model._k.map_trajectories(particles, paths, repeats, *self._kernel_args(m), out)
        return out

    def _lookup(self, m: StepMap, q: np.ndarray) -> np.ndarray:
        return self._run(m, np.ascontiguousarray(q), np.zeros((1, 3)))[0]

    def trajectories(self, particles, paths, n: int, repeats: int = 1) -> np.ndarray:
        return self._run(self.get(n), particles, paths, repeats)

    def jacobian(self, particles, paths, n: int) -> np.ndarray:
        m = self.get(n)
        out = np.zeros((len(paths), len(particles), 2, 2))
        if len(paths) and len(particles):
            self.model._k.map_jacobian(particles, paths, *self._kernel_args(m), out)
        return out

    def describe(self) -> dict:
        """Build facts of every map held, by scan count."""
        return {
            n: dict(m.info, nbytes=m.nbytes, options=asdict(self.options))
            for n, m in self._maps.items()
        }


class _Progress:
    """Build progress on stderr: a bar on a terminal, a few lines otherwise."""

    def __init__(self, n: int, v: float, *, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.head = f"tvflow: building step map (n = {n} scans, v = {v:g})"
        self.t0 = time.perf_counter()
        self.last = -1.0
        if enabled and not self.tty:
            print(self.head + " ...", file=sys.stderr, flush=True)

    def __call__(self, stage: str, frac: float) -> None:
        if not self.enabled or not self.tty:
            return
        bar = "#" * int(20 * frac)
        print(
            f"\r{self.head}: {stage:6s} [{bar:<20s}] {100 * frac:5.1f}% "
            f"{time.perf_counter() - self.t0:6.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def done(self, elapsed: float) -> None:
        if self.enabled:
            end = "\n" if self.tty else ""
            print(f"{end}tvflow: step map built in {elapsed:.1f} s", file=sys.stderr, flush=True)
