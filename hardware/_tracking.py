"""Keep N bead identities from frame to frame, whatever the detector saw this time."""

from __future__ import annotations

import numpy as np

from ._detect import Detection
from ._errors import HardwareGlitch
from ._validate import positive


class Tracker:
    """Pairs each frame's detections with the N tracked beads (optimal assignment).

    Detections are paired with where each bead is expected: the controller's prediction
    after the last scan when there is one (a bead on the path moves ~10 µm per step),
    else its last position. When exactly N beads are seen, all are paired; otherwise a
    bead with no detection within `max_jump` µm of its expected place keeps its last
    position and is marked stale, and detections nobody claims are ignored. Both are
    reported as warnings, and the loop goes on with N positions.

    Args:
        count: N, the number of beads to track.
        max_jump: largest plausible distance from the expected place [µm].
    """

    def __init__(self, count: int, *, max_jump: float = 6.0) -> None:
        self.count = int(count)
        self.max_jump = positive(max_jump, "max_jump")
        self.positions: np.ndarray | None = None
        """Tracked positions [µm] (N, 2), or None before the first frame."""
        self.stale_frames = np.zeros(self.count, dtype=int)

    def update(
        self, detection: Detection, expected=None
    ) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
        """(positions (N, 2) µm, stale (N,) bool, warnings) after this frame.

        Args:
            detection: this frame's detection.
            expected: where each tracked bead should be now [µm] (N, 2), e.g. the
                controller's predicted positions; None: the last positions.
        """
        from scipy.optimize import linear_sum_assignment

        seen = detection.positions
        if self.positions is None:
            if len(seen) != self.count:
                raise HardwareGlitch(
                    f"the first frame shows {len(seen)} beads, expected {self.count}"
                )
            self.positions = seen.copy()
            return self.positions.copy(), np.zeros(self.count, dtype=bool), ()
        warnings: list[str] = []
        new = self.positions.copy()
        ref = self.positions
        if expected is not None:
            exp = np.asarray(expected, dtype=np.float64)
            if exp.shape == ref.shape and np.isfinite(exp).all():
                ref = exp
        matched = np.zeros(self.count, dtype=bool)
        if len(seen):
            d = np.linalg.norm(ref[:, None, :] - seen[None, :, :], axis=2)
            rows, cols = linear_sum_assignment(d)
            ok = (
                np.ones(len(rows), dtype=bool)
                if len(seen) == self.count
                else d[rows, cols] <= self.max_jump
            )
            new[rows[ok]] = seen[cols[ok]]
            matched[rows[ok]] = True
            extra = len(seen) - int(ok.sum())
            if extra > 0:
                warnings.append(f"{extra} detection(s) matched no tracked bead: ignored")
        stale = ~matched
        self.stale_frames = np.where(stale, self.stale_frames + 1, 0)
        if stale.any():
            warnings.append(
                f"bead(s) {np.flatnonzero(stale).tolist()} not seen: using the last position"
            )
        self.positions = new
        return new.copy(), stale, tuple(warnings)
