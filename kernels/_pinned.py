"""Stuck beads: beads that ignore the flow (stuck to the glass), for both simulated plants
and for a controller that knows which beads are stuck.

`PinnedFlow` wraps a `FlowModel`: its trajectories leave the pinned beads where they
start (in the final positions and in every recorded frame), and its step Jacobian is the
identity for them (X_final = X_0). Everything else is the wrapped model's. Diffusion and
contacts are the plants' business and act on pinned beads as on the others.

`choose_stuck` draws which beads are stuck for `[run] stuck_fraction`: one draw for both
plants, like `bead_radii`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from tvflow.core import count, finite_real, indices

NOT_WRAPPED = frozenset({"score_candidates", "program"})
"""`FlowModel` methods a `PinnedFlow` does not offer: the fused decision kernel and the
program kernel move every bead as free, so a controller falls back to `trajectories`
and `step_jacobian` (it checks `hasattr`)."""


class PinnedFlow:
    """A `FlowModel` whose `pinned` beads do not move with the flow.

    Args:
        model: the `FlowModel` (or another `PinnedFlow`: its pins are replaced).
        pinned: bead indices, or a bool mask of shape (N,), of the beads left in place.
    """

    def __init__(self, model, pinned) -> None:
        self.base: Any = model.base if isinstance(model, PinnedFlow) else model
        """The wrapped `FlowModel`."""
        mask = np.asarray(pinned)
        if mask.dtype != bool:
            idx = indices("pinned", [int(i) for i in mask.reshape(-1)])
            mask = np.zeros(max(idx, default=-1) + 1, dtype=bool)
            mask[list(idx)] = True
        mask = mask.reshape(-1).copy()
        mask.setflags(write=False)
        self.pinned = mask
        """Bool mask (at least as long as the highest pinned index; beads past it are free)."""

    def __getattr__(self, name: str):
        if name in NOT_WRAPPED or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.base, name)

    def _mask(self, n: int) -> np.ndarray:
        m = np.zeros(n, dtype=bool)
        k = min(n, len(self.pinned))
        m[:k] = self.pinned[:k]
        return m

    def trajectories(self, particles, paths, *, scan_count: int, record_every: int | None = None):
        """`FlowModel.trajectories` with the pinned beads held at their start: final
        positions (C, N, 2) [µm]; with `record_every`, also the frames (C, N, K, 2)."""
        out = self.base.trajectories(
            particles, paths, scan_count=scan_count, record_every=record_every
        )
        start = np.asarray(particles, dtype=np.float64)
        m = self._mask(len(start))
        if not m.any():
            return out
        if record_every is None:
            out = np.array(out, dtype=np.float64)
            out[:, m] = start[m]
            return out
        final, hist = (np.array(a, dtype=np.float64) for a in out)
        final[:, m] = start[m]
        hist[:, m] = start[m][:, None, :]
        return final, hist

    def step_jacobian(self, particles, paths, *, scan_count: int) -> np.ndarray:
        """∂X_final/∂X_0 (C, N, 2, 2): the wrapped model's, the identity for pinned beads."""
        jac = np.array(
            self.base.step_jacobian(particles, paths, scan_count=scan_count), dtype=np.float64
        )
        m = self._mask(jac.shape[1])
        jac[:, m] = np.eye(2)
        return jac

    def with_velocity_factor(self, velocity_factor: float) -> PinnedFlow:
        """The wrapped model at another v, with the same pins."""
        return PinnedFlow(self.base.with_velocity_factor(velocity_factor), self.pinned)


def choose_stuck(count_: int, fraction: float, rng) -> tuple[int, ...]:
    """Which of `count_` beads are stuck for `[run] stuck_fraction` = `fraction` in [0, 1):
    round(fraction · count_) distinct indices drawn without replacement from the numpy
    Generator `rng`, sorted."""
    n = count("particle count", count_)
    f = finite_real("run.stuck_fraction", fraction, lo=0.0, hi=1.0, hi_open=True)
    k = round(f * n)
    if k == 0:
        return ()
    return tuple(sorted(int(i) for i in rng.choice(n, size=k, replace=False)))
