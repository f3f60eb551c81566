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

import contextlib
import hashlib
import json
import os
import time
import uuid
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tvflow.core import finite_real

FORMAT_VERSION = 4
"""Bumped whenever the build or the stored layout changes: older files are never read."""
ESTIMATE_GROWTH = 30.0
"""Assumed most growth of the error estimate from one composition to the next: a
composition whose inputs' bounds, times this, stay under the tolerance is not checked
(measured growth per squaring: 2–10 at v = 9)."""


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
        cache_dir: folder of the disk cache; None = `default_cache_dir()`.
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
        half_length: l [µm].
        heat_spot_radius: a [µm].
        amplitude: the amplitude profile's name.
        displacement_prefactor: C = (3/2) α β ΔT0².
        velocity_factor: v.
        table_spacing: node spacing of the per-scan table [µm].
        table_box: (X, Y) [µm], the per-scan table's half-widths.
        arch: where the kernels run.
    """

    table: object
    table_geo: object
    multipole: object
    far: object
    scale: float
    half_length: float
    heat_spot_radius: float
    amplitude: str
    displacement_prefactor: float
    velocity_factor: float
    table_spacing: float
    table_box: tuple[float, float]
    arch: str

    def field_doc(self) -> dict:
        """Everything about the flow that changes Φ (α, β, ΔT0 and v only through C·v)."""
        return {
            "half_length": self.half_length,
            "heat_spot_radius": self.heat_spot_radius,
            "amplitude": self.amplitude,
            "scale": self.displacement_prefactor * self.velocity_factor,
            "table_spacing": self.table_spacing,
        }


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


class MapStore:
    """An LRU of step maps and squaring levels, bounded by bytes (host + device)."""

    def __init__(self, limit_bytes: int) -> None:
        self.limit_bytes = int(limit_bytes)
        self._items: OrderedDict[tuple, tuple[object, int]] = OrderedDict()
        self.nbytes = 0

    def get(self, key: tuple):
        item = self._items.get(key)
        if item is None:
            return None
        self._items.move_to_end(key)
        return item[0]

    def put(self, key: tuple, value, nbytes: int) -> None:
        if key in self._items:
            self.nbytes -= self._items.pop(key)[1]
        self._items[key] = (value, int(nbytes))
        self.nbytes += int(nbytes)
        while self.nbytes > self.limit_bytes and len(self._items) > 1:
            _, (_, b) = self._items.popitem(last=False)
            self.nbytes -= b

    def __len__(self) -> int:
        return len(self._items)

    def keys(self) -> list[tuple]:
        return list(self._items)


class StepMapCache:
    """The step maps of one velocity factor, by scan count.

    Args:
        constants: `MapConstants` of the model.
        options: `StepMapOptions`.
        store: the in-memory LRU (shared between models of different v); None = a new one.
    """

    def __init__(self, constants: MapConstants, options: StepMapOptions, store=None) -> None:
        if not isinstance(options, StepMapOptions):
            raise ValueError(f"map_options must be a StepMapOptions, got {options!r}")
        self.constants = constants
        self.options = options
        self.store = store if store is not None else MapStore(int(options.memory_limit_mb * 2**20))
        self._builder = None
        self._sets: dict[tuple[int, ...], tuple] = {}
        self._keys: dict[int, tuple[int, str]] = {}
        self._field_key = json.dumps(constants.field_doc(), sort_keys=True)

    # -- keys and disk -----------------------------------------------------------------
    def key(self, scan_count: int) -> str:
        """Digest of everything that changes Φ (and of the format version)."""
        held = self._keys.get(scan_count)
        if held is not None and held[0] == FORMAT_VERSION:
            return held[1]
        o = asdict(self.options)
        for name in ("cache_dir", "disk_cache", "progress", "memory_limit_mb"):
            o.pop(name)
        doc = {"format": FORMAT_VERSION, "scan_count": scan_count, **o}
        doc.update(self.constants.field_doc())
        key = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]
        self._keys[scan_count] = (FORMAT_VERSION, key)
        return key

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
                if info.get("format") != FORMAT_VERSION:
                    return None
                return StepMap(
                    scan_count, z["coefficients"], z["grids"], z["index"], z["meta"], info
                )
        except (OSError, ValueError, KeyError):
            return None  # a damaged cache file is rebuilt

    def _save(self, m: StepMap) -> None:
        if not self.options.disk_cache:
            return
        f = self.path(m.scan_count)
        # Write-then-rename: a reader (another worker of a sweep) sees no file or a whole
        # one; two builders of the same map each write their own temporary file, and the
        # last rename wins with identical contents. A failed write leaves nothing behind.
        tmp = f.with_suffix(f".{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp.npz")
        try:
            f.parent.mkdir(parents=True, exist_ok=True)
            np.savez(
                tmp,
                coefficients=m.coefficients,
                grids=m.grids,
                index=m.index,
                meta=m.meta,
                info=json.dumps(m.info),
            )
            os.replace(tmp, f)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
            if not isinstance(exc, OSError):
                raise
            # a read-only cache folder only costs a rebuild next time

    # -- building ----------------------------------------------------------------------
    def get(self, scan_count: int) -> StepMap:
        """The map for `scan_count`, from memory, disk, or built now."""
        mkey = ("map", self._field_key, self.key(scan_count))
        m = self.store.get(mkey)
        if m is None:
            t0 = time.perf_counter()
            m = self._load(scan_count)
            if m is not None:
                m.info["loaded_s"] = time.perf_counter() - t0
            else:
                m = self._build(scan_count)
                self._save(m)
            self.store.put(mkey, m, 2 * m.nbytes)
        return m

    def _base_rects(self):
        from ._squaring import Rect, snap_down, snap_up

        c, o = self.constants, self.options
        l, a = c.half_length, c.heat_spot_radius
        x_tab, y_tab = c.table_box
        s = self._index_cell()
        half = snap_up(max(o.box_half_width, x_tab + 10.0, y_tab + 10.0), s)
        outer = max(o.outer_half_width, half + 4 * o.outer_spacing)
        return (
            Rect(
                snap_down(-(l + 4.5 * a), s),
                snap_up(l + 5.5 * a, s),
                0.0,
                snap_up(5.0 * a, s),
                o.fine_spacing,
            ),
            Rect(-half, half, 0.0, half, o.coarse_spacing),
            Rect(-outer, outer, 0.0, outer, o.outer_spacing),
        )

    def _index_cell(self) -> float:
        return 2.0 * self.options.fine_spacing

    def builder(self):
        if self._builder is None:
            from ._squaring import Builder

            o = self.options
            self._builder = Builder(
                self.constants,
                base=self._base_rects(),
                index_cell=self._index_cell(),
                tolerance_nm=o.tolerance_nm,
                min_spacing=o.fine_spacing / 2**o.max_refinements,
            )
        return self._builder

    def _needs_check(self, *inputs) -> bool:
        """Whether a composition of these inputs could miss the tolerance: their error
        bounds grown by `ESTIMATE_GROWTH` reach it."""
        bound = max(lev.error_bound_nm for lev in inputs)
        return bound * ESTIMATE_GROWTH >= self.options.tolerance_nm

    def _compose(self, a, b):
        check = self._needs_check(a, b)
        t = self.builder().compose(a, b, check=check)
        if check:
            t.error_bound_nm = t.worst_estimate_nm
        else:
            t.error_bound_nm = max(a.error_bound_nm, b.error_bound_nm) * ESTIMATE_GROWTH
        return t

    def level(self, k: int, progress=None):
        """The squaring level Φ_{2^k} (device), from the shared store or built now."""
        lkey = ("level", self._field_key, self.key(0), k)
        lev = self.store.get(lkey)
        if lev is None:
            if k == 0:
                lev = self.builder().seed()
                lev.error_bound_nm = self.options.tolerance_nm  # unknown: check Φ₂
            else:
                half = self.level(k - 1, progress)
                lev = self._compose(half, half)
            self.store.put(lkey, lev, 2 * lev.nbytes)
            if progress is not None:
                progress(f"Φ_{2**k}", 0.0)
        return lev

    def _build(self, n: int) -> StepMap:
        from ._progress import Progress

        c = self.constants
        title = f"building step map (n = {n} scans, v = {c.velocity_factor:g})"
        bits = [k for k in range(n.bit_length()) if n >> k & 1]
        steps = n.bit_length() + len(bits) - 1
        progress = Progress(title, enabled=self.options.progress)
        done = [0]

        def tick(stage: str, _frac: float) -> None:
            done[0] += 1
            progress(stage, done[0] / max(1, steps))

        levels = [self.level(k, tick) for k in bits]
        t = levels[0]
        worst = t.worst_estimate_nm
        unresolved = t.unresolved_cells
        for lev in levels[1:]:
            t = self._compose(t, lev)
            tick(f"Φ_{t.scans}", 0.0)
            worst = max(worst, t.worst_estimate_nm)
            unresolved += t.unresolved_cells
        elapsed = progress.done()
        base = self._base_rects()
        rects = [[r.x_lo, r.x_hi, r.y_lo, r.y_hi, r.h] for r in t.rects if r not in base]
        info = {
            "format": FORMAT_VERSION,
            "method": "squaring",
            "scan_count": n,
            "velocity_factor": c.velocity_factor,
            "binary_digits": bits,
            "grids": len(t.rects),
            "nodes": int(t.grids[:, 7] @ t.grids[:, 8]),
            "patches": rects,
            "worst_estimate_nm": worst,
            "error_bound_nm": t.error_bound_nm,
            "unresolved_cells": unresolved,
            "build_s": elapsed,
            "arch": c.arch,
        }
        coef = self.builder().to_host(t)
        return StepMap(n, coef, t.grids.copy(), t.index, t.meta, info, _device=t.device)

    # -- evaluation --------------------------------------------------------------------
    def device(self, m: StepMap) -> tuple:
        """(coefficients, grids, index, meta) of `m` on the device as a set of one map,
        copied there on first use."""
        if m._device is None:
            m._device = _upload_set(m.coefficients, m.grids, m.index[None], m.meta[None])
        return m._device

    def map_set(self, counts: tuple[int, ...]) -> tuple[tuple, np.ndarray]:
        """The maps of `counts` as one set on the device, for one scoring kernel call:
        ((coefficients f32, grids, index (J, ny, nx), meta (J, 5)), scan counts (J,))."""
        maps = [self.get(n) for n in counts]
        ident = tuple(id(m) for m in maps)
        held = self._sets.get(counts)
        if held is not None and held[0] == ident:
            return held[1], held[2]
        if len(maps) == 1:
            m = maps[0]
            arrays = _upload_set(
                m.coefficients, m.grids, m.index[None], m.meta[None], coef_dtype=np.float32
            )
        else:
            from . import _ti_stepmap as tsm

            coefs, rows, idxs, metas = [], [], [], []
            coef_base = grid_base = 0
            for m in maps:
                r = m.grids.copy()
                r[:, tsm.OFFSET] += coef_base
                meta = m.meta.copy()
                meta[tsm.META_OUTER_G] += grid_base
                coefs.append(m.coefficients)
                rows.append(r)
                idxs.append(m.index + np.int32(grid_base))
                metas.append(meta)
                coef_base += len(m.coefficients)
                grid_base += len(r)
            arrays = _upload_set(
                np.concatenate(coefs),
                np.concatenate(rows),
                np.stack(idxs),
                np.stack(metas),
                coef_dtype=np.float32,
            )
        scans = np.array([float(n) for n in counts])
        if len(self._sets) > 8:
            self._sets.clear()
        self._sets[counts] = (ident, arrays, scans)
        return arrays, scans

    def trajectories(self, particles, paths, n: int, repeats: int = 1) -> np.ndarray:
        """Lab positions after `repeats` × Φ_n, shape (C, N, 2)."""
        from . import _ti_stepmap as tsm

        m = self.get(n)
        out = np.empty((len(paths), len(particles), 2))
        if len(paths) and len(particles):
            c = self.constants
            tsm.make().trajectories(
                particles, paths, repeats, *self.device(m), float(n), c.multipole, c.far, out
            )
        return out

    def jacobian(self, particles, paths, n: int) -> np.ndarray:
        """∂Φ_n/∂p in the lab frame, shape (C, N, 2, 2)."""
        from . import _ti_stepmap as tsm

        m = self.get(n)
        out = np.zeros((len(paths), len(particles), 2, 2))
        if len(paths) and len(particles):
            c = self.constants
            tsm.make().jacobians(
                particles, paths, *self.device(m), float(n), c.multipole, c.far, out
            )
        return out

    def describe(self) -> dict:
        """Build facts of every map of this velocity factor held in memory, by scan count."""
        out = {}
        for key in self.store.keys():
            if key[0] == "map" and key[1] == self._field_key:
                m = self.store.get(key)
                out[m.scan_count] = dict(m.info, nbytes=m.nbytes, options=asdict(self.options))
        return out


def _upload_set(
    coef: np.ndarray,
    grids: np.ndarray,
    index: np.ndarray,
    meta: np.ndarray,
    *,
    coef_dtype=np.float64,
):
    """Device copies of a map set's arrays, as the kernels take them (the coefficients
    as `coef_dtype`: f64 for trajectories and Jacobians, f32 for the scoring kernel)."""
    import taichi as ti

    out = []
    for a in (coef.astype(coef_dtype, copy=False), grids, index, meta):
        kind = {np.dtype(np.int32): ti.i32, np.dtype(np.float32): ti.f32}.get(a.dtype, ti.f64)
        nd = ti.ndarray(dtype=kind, shape=a.shape)
        nd.from_numpy(np.ascontiguousarray(a))
        out.append(nd)
    return tuple(out)
