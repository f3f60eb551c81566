"""Random candidate scan paths, drawn in the window and filtered by the path constraints."""

from __future__ import annotations

import math

import numpy as np

from ._geometry import nearest_distance

DRAW_LIMIT_FACTOR = 100
"""Raw draws allowed per decision, as a multiple of `max_candidates`, before giving up."""

_CHUNK = 256
"""Fewest raw candidates generated at once."""


class CandidateSampler:
    """One stream of random candidates: centre uniform in the window, angle in [0, 2π).

    Each candidate also carries a uniform number u in [0, 1) for a controller's duration
    choice. Candidates that violate a constraint are skipped before the model sees them
    (they cost no trajectory evaluation). A controller that stops early hands the unused
    rest of its batch back (`unread`), so the candidates examined in a run do not depend on
    the batch size: `batch` is purely a performance setting.

    Args:
        window: (xmin, ymin, xmax, ymax) [µm] for path centres.
        half_length: l [µm], half the scan segment length.
        rng: the random stream.
        min_distance: each particle must be at least this far from the segment [µm].
    """

    def __init__(
        self,
        window: tuple[float, float, float, float],
        half_length: float,
        rng: np.random.Generator,
        *,
        min_distance: float = 0.0,
    ) -> None:
        self.window = window
        self.half_length = half_length
        self.rng = rng
        self.min_distance = min_distance
        self._pending = np.zeros((0, 4))
        self._last_rows = np.zeros((0, 4))
        self._last_index = np.zeros(0, dtype=np.intp)

    def raw(self, count: int) -> np.ndarray:
        """`count` fresh unconstrained candidates from the generator, shape (count, 4).

        Rows are [centre_x µm, centre_y µm, angle rad, u]. Each row takes four consecutive
        uniforms of the generator.
        """
        x0, y0, x1, y1 = self.window
        u = self.rng.random((count, 4))
        # In place, column by column: x0 + (x1 − x0) u bit for bit, without copies.
        u[:, 0] *= x1 - x0
        u[:, 0] += x0
        u[:, 1] *= y1 - y0
        u[:, 1] += y0
        u[:, 2] *= 2.0 * math.pi
        return u

    def _take(self, count: int) -> np.ndarray:
        """The next `count` raw rows of the stream (pending rows first)."""
        if len(self._pending) < count:
            fresh = self.raw(max(count - len(self._pending), _CHUNK))
            self._pending = np.concatenate([self._pending, fresh]) if len(self._pending) else fresh
        rows, self._pending = self._pending[:count], self._pending[count:]
        return rows

    def draw(
        self,
        count: int,
        particles: np.ndarray,
        *,
        max_distance: float = math.inf,
        draw_budget: int,
    ) -> tuple[np.ndarray, int]:
        """The next `count` candidates of the stream that satisfy the constraints.

        Args:
            count: how many valid candidates are wanted.
            particles: positions [µm], shape (N, 2), the constraints refer to.
            max_distance: the nearest particle must be within this distance [µm].
            draw_budget: raw rows allowed; fewer than `count` come back when it runs out.

        Returns:
            (candidates (k, 4) with k <= count, in stream order; raw rows used).
        """
        constrained = len(particles) > 0 and (
            self.min_distance > 0.0 or math.isfinite(max_distance)
        )
        rows_all: list[np.ndarray] = []
        index_all: list[np.ndarray] = []
        used = have = 0
        while have < count and used < draw_budget:
            k = min(
                count - have if not constrained else max(count - have, _CHUNK), draw_budget - used
            )
            rows = self._take(k)
            if constrained:
                near = nearest_distance(rows[:, :3], particles, self.half_length)
                ok = np.flatnonzero((near >= self.min_distance) & (near <= max_distance))
            else:
                ok = np.arange(k)
            ok = ok[: count - have]
            if len(ok) == count - have:
                # Rows after the last one needed go back, unread.
                self._pending = np.concatenate([rows[ok[-1] + 1 :], self._pending])
                rows = rows[: ok[-1] + 1]
            index_all.append(ok + int(sum(len(r) for r in rows_all)))
            rows_all.append(rows)
            used += len(rows)
            have += len(ok)
        if len(rows_all) == 1:  # one pass (always when unconstrained): no copies
            self._last_rows, self._last_index = rows_all[0], index_all[0]
            if len(self._last_index) == len(self._last_rows):
                return self._last_rows, used
        else:
            self._last_rows = np.concatenate(rows_all) if rows_all else np.zeros((0, 4))
            self._last_index = np.concatenate(index_all) if index_all else np.zeros(0, np.intp)
        return self._last_rows[self._last_index], used

    def unread(self, used: int) -> None:
        """Give back what the last `draw` returned after its first `used` candidates.

        The raw rows behind them (valid or not) return to the front of the stream.
        """
        if used >= len(self._last_index):
            return
        cut = self._last_index[used - 1] + 1 if used > 0 else 0
        self._pending = np.concatenate([self._last_rows[cut:], self._pending])
        self._last_rows = self._last_rows[:cut]
        self._last_index = self._last_index[:used]
