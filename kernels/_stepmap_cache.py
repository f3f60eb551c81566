"""`StepMapCache`: the step maps of one velocity factor, from memory, disk or built now.

Maps and squaring levels are held in a `MapStore`, an LRU bounded by bytes and shared by
every model made by `FlowModel.with_velocity_factor`; on disk they are kept by
`_stepmap_disk`. A map is built by squaring (`_squaring`) and evaluated by the kernels of
`_ti_stepmap_eval`.
"""

from __future__ import annotations

import json
import time
from collections import OrderedDict
from dataclasses import asdict
from pathlib import Path

import numpy as np

from . import _stepmap_disk as disk
from ._runtime import to_device, to_host
from ._stepmap import MapConstants, StepMap, StepMapOptions

ESTIMATE_GROWTH = 30.0
"""Assumed most growth of the error estimate from one composition to the next: a
composition whose inputs' bounds, times this, stay under the tolerance is not checked
(measured growth per squaring: 2–10 at v = 9)."""


SERIAL_LOOKUPS = 1024
"""Largest trajectory or Jacobian launch (paths × particles × repeats look-ups) run on one
CPU thread: the LM refinement's launches are a few paths of a few beads each, where the
thread pool's wake-up (≈ 75 µs a launch) cost more than the look-ups."""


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
        self._tails: dict[int, np.ndarray] = {}
        self._keys: dict[int, tuple[int, str]] = {}
        self._field_key = json.dumps(constants.field_doc(), sort_keys=True)

    # -- keys and disk -----------------------------------------------------------------
    def key(self, scan_count: int) -> str:
        """Digest of everything that changes Φ (and of the format version)."""
        held = self._keys.get(scan_count)
        if held is not None and held[0] == disk.FORMAT_VERSION:
            return held[1]
        key = disk.map_key(self.options, self.constants, scan_count)
        self._keys[scan_count] = (disk.FORMAT_VERSION, key)
        return key

    def path(self, scan_count: int) -> Path:
        """The disk cache's file of the map for `scan_count`."""
        return disk.map_path(self.options, self.key(scan_count))

    # -- building ----------------------------------------------------------------------
    def held(self, scan_count: int) -> bool:
        """Whether the map for `scan_count` is in memory (a look-up needs no build)."""
        return self.store.get(("map", self._field_key, self.key(scan_count))) is not None

    def load(self, scan_count: int) -> bool:
        """The map for `scan_count` into memory from the disk cache (another process
        built it); False when it is in neither (using it would build it)."""
        mkey = ("map", self._field_key, self.key(scan_count))
        if self.store.get(mkey) is not None:
            return True
        if not self.options.disk_cache:
            return False
        t0 = time.perf_counter()
        m = disk.load_map(self.path(scan_count), scan_count)
        if m is None:
            return False
        m.info["loaded_s"] = time.perf_counter() - t0
        self.store.put(mkey, m, 2 * m.nbytes)
        return True

    def get(self, scan_count: int) -> StepMap:
        """The map for `scan_count`, from memory, disk, or built now."""
        mkey = ("map", self._field_key, self.key(scan_count))
        m = self.store.get(mkey)
        if m is None:
            t0 = time.perf_counter()
            m = (
                disk.load_map(self.path(scan_count), scan_count)
                if self.options.disk_cache
                else None
            )
            if m is not None:
                m.info["loaded_s"] = time.perf_counter() - t0
            else:
                m = self._build(scan_count)
                if self.options.disk_cache:
                    disk.save_map(self.path(scan_count), m)
            self.store.put(mkey, m, 2 * m.nbytes)
        return m

    def _base_rects(self):
        from ._squaring import Rect, snap_down, snap_up

        c, o = self.constants, self.options
        l, a = c.params.half_length, c.params.heat_spot_radius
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
        title = f"building step map (n = {n} scans, v = {c.params.velocity_factor:g})"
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
            "format": disk.FORMAT_VERSION,
            "method": "squaring",
            "scan_count": n,
            "velocity_factor": c.params.velocity_factor,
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

    def map_set(self, counts: tuple[int, ...]) -> tuple[tuple, np.ndarray, object]:
        """The maps of `counts` as one set on the device, for one scoring kernel call:
        ((coefficients f32, grids, index (J, ny, nx), meta (J, 5)), scan counts (J,),
        far-field tail rows (J, TAIL_COLUMNS) on the device, see `_far_tail`)."""
        maps = [self.get(n) for n in counts]
        ident = tuple(id(m) for m in maps)
        held = self._sets.get(counts)
        if held is not None and held[0] == ident:
            return held[1], held[2], held[3]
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
        tail = to_device(np.stack([self.tail_row(n) for n in counts]), np.float64)
        if len(self._sets) > 8:
            self._sets.clear()
        self._sets[counts] = (ident, arrays, scans, tail)
        return arrays, scans, tail

    def tail_row(self, scan_count: int) -> np.ndarray:
        """The closed-form far-field tail of the map for `scan_count` (`_far_tail`),
        computed once per scan count."""
        row = self._tails.get(scan_count)
        if row is None:
            from . import _ti_stepmap_eval
            from ._far_tail import check_rings, tail_coefficients, with_radius

            c = self.constants
            coef = tail_coefficients(to_host(c.multipole), to_host(c.far), scan_count)
            rings = check_rings(c, coef)

            def errors_of(k: int) -> np.ndarray:
                err = np.empty((rings.shape[1], 3))
                points = np.ascontiguousarray(rings[k])
                _ti_stepmap_eval.tail_errors(
                    points, coef[None], int(scan_count), c.multipole, c.far, err
                )
                return err

            row = self._tails[scan_count] = with_radius(coef, rings, errors_of)
        return row

    def trajectories(self, particles, paths, n: int, repeats: int = 1) -> np.ndarray:
        """Lab positions after `repeats` × Φ_n, shape (C, N, 2)."""
        from . import _ti_stepmap_eval

        m = self.get(n)
        out = np.empty((len(paths), len(particles), 2))
        if len(paths) and len(particles):
            c = self.constants
            serial = self._serial(len(paths) * len(particles) * repeats)
            _ti_stepmap_eval.trajectories(
                particles, paths, repeats, *self.device(m), float(n), c.multipole, c.far, out,
                serial,
            )  # fmt: skip
        return out

    def _serial(self, lookups: int) -> bool:
        """Whether a launch of this many look-ups runs on one CPU thread: waking the
        thread pool costs about as much as `SERIAL_LOOKUPS` look-ups (≈ 75 µs on 2 cores)."""
        return self.constants.arch == "cpu" and lookups <= SERIAL_LOOKUPS

    def jacobian(self, particles, paths, n: int) -> np.ndarray:
        """∂Φ_n/∂p in the lab frame, shape (C, N, 2, 2)."""
        from . import _ti_stepmap_eval

        m = self.get(n)
        out = np.zeros((len(paths), len(particles), 2, 2))
        if len(paths) and len(particles):
            c = self.constants
            serial = self._serial(len(paths) * len(particles))
            _ti_stepmap_eval.jacobians(
                particles, paths, *self.device(m), float(n), c.multipole, c.far, out, serial
            )
        return out

    def program(self, particles, paths, counts, held) -> tuple[np.ndarray, np.ndarray]:
        """`FlowModel.program` (checked inputs): the set of the maps `held` on the device
        (f32 coefficients, as for scoring), one launch."""
        from . import _ti_stepmap_eval

        T, K, N = paths.shape[0], paths.shape[1], particles.shape[1]
        pos = np.empty((T, K, N, 2))
        jac = np.empty((T, K, N, 4))
        if T and K and N:
            arrays, scans, _ = self.map_set(tuple(int(n) for n in held))
            which = np.searchsorted(held, counts).astype(np.int32)
            c = self.constants
            serial = self._serial(2 * T * K * N)
            _ti_stepmap_eval.program(
                particles, paths, which, *arrays, scans, c.multipole, c.far, pos, jac, serial
            )
        return pos, jac.reshape(T, K, N, 2, 2)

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
    return (to_device(coef, coef_dtype), to_device(grids), to_device(index), to_device(meta))
