"""Scan-by-scan predictions of one path at any velocity factor v, with ∂/∂v: what the
online estimator (`OnlineCalibration`) and the offline fit (`fit_velocity_factor`) both
linearise about.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import replace

import numpy as np

SENSITIVITY_STEP = 1e-3
"""Relative step δ of the forward difference ∂Φ/∂v ≈ (Φ_{v(1+δ)} − Φ_v) / (v δ)."""


def model_with_velocity_factor(model, velocity_factor: float, *, mode: str | None = None):
    """A `FlowModel` like `model` with another v (and optionally another mode).

    Uses `model.with_velocity_factor` where the kernels provide it (same mode only);
    otherwise builds a new model with the same arch, precision and options.
    """
    from tvflow.kernels import FlowModel

    mode = model.mode if mode is None else mode
    if mode == model.mode and hasattr(model, "with_velocity_factor"):
        return model.with_velocity_factor(float(velocity_factor))
    options = {}
    if mode == "map":
        maps = getattr(model, "_maps", None)
        if maps is not None:
            options["map_options"] = maps.options
    return FlowModel(
        replace(model.params, velocity_factor=float(velocity_factor)),
        arch=model.arch,
        precision=model.precision,
        mode=mode,
        table_spacing=getattr(model, "table_spacing", 0.1),
        **options,
    )


class ScanPredictor:
    """Scan-by-scan predictions of one path at any v, with ∂/∂v (per-scan table models).

    Args:
        model: any `FlowModel`; its flow parameters (but v) and arch are used.
        cache_size: how many velocity factors keep their model.
    """

    def __init__(self, model, *, cache_size: int = 8) -> None:
        self._base = model
        self._cache: OrderedDict[float, object] = OrderedDict()
        self._size = int(cache_size)

    def model_at(self, velocity_factor: float):
        """The table-mode model at `velocity_factor`."""
        v = float(velocity_factor)
        m = self._cache.get(v)
        if m is None:
            if self._base.mode == "table" and self._base.params.velocity_factor == v:
                m = self._base
            else:
                m = model_with_velocity_factor(self._base, v, mode="table")
            self._cache[v] = m
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(v)
        return m

    def apply(self, start, program, *, velocity_factor: float) -> np.ndarray:
        """Positions after a scan program at v [µm], (N, 2); start rows must be finite.

        Args:
            start: (N, 2) positions [µm].
            program: [(path (3,), scan_count), ...], applied in order.
            velocity_factor: v.
        """
        x = np.asarray(start, dtype=np.float64)
        model = self.model_at(velocity_factor)
        for path, n in program:
            if n >= 1 and len(x):
                x = model.trajectories(
                    x, np.asarray(path, dtype=np.float64).reshape(1, 3), scan_count=int(n)
                )[0]
        return x

    def predict(
        self, start, path=None, *, scan_count: int = 0, velocity_factor: float, program=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(Φ_v(start), ∂Φ_v(start)/∂v) [µm], both shape (N, 2).

        Args:
            start: (N, 2) positions [µm]; non-finite rows give NaN rows.
            path, scan_count: one path (3,) and its scans; or
            program: [(path, scan_count), ...] applied in order (several segments).
            velocity_factor: v.
        """
        x = np.asarray(start, dtype=np.float64)
        out = np.full_like(x, np.nan)
        sens = np.full_like(x, np.nan)
        if program is None:
            program = [] if path is None else [(path, scan_count)]
        program = [(p, int(n)) for p, n in program if int(n) >= 1]
        ok = np.isfinite(x).all(1)
        if not ok.any() or not program:
            return out, sens
        v = float(velocity_factor)
        dv = v * SENSITIVITY_STEP
        a = self.apply(x[ok], program, velocity_factor=v)
        b = self.apply(x[ok], program, velocity_factor=v + dv)
        out[ok] = a
        sens[ok] = (b - a) / dv
        return out, sens


def scan_program(decision) -> list[tuple[np.ndarray, int]]:
    """[(path (3,), scan_count), ...] that a decision applies, in order ([] when idle).

    Reads `decision.segments` (several paths per period) where present, else
    `decision.path` and `decision.scan_count`.
    """
    segments = getattr(decision, "segments", None) or ()
    program = [
        (np.asarray(s.path, dtype=np.float64), int(s.scan_count))
        for s in segments
        if getattr(s, "path", None) is not None and int(getattr(s, "scan_count", 0) or 0) >= 1
    ]
    if program:
        return program
    path = getattr(decision, "path", None)
    n = int(getattr(decision, "scan_count", 0) or 0)
    return [] if path is None or n < 1 else [(np.asarray(path, dtype=np.float64), n)]
