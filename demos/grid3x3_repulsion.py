"""Fig. 2e/f: the approach to the dense 3 × 3 grid with pairwise repulsion (σ = γL + δV_LJ).

Without repulsion particles pass through each other (Fig. 2d); with it they keep their
excluded volume: no pair comes closer than a bead diameter (3 µm). The histogram of pair
distances over the last five steps shows the grid's discrete distances (Fig. 2f).

Run: ``tvflow demo grid3x3-repulsion`` (add ``--tiny`` for a seconds-long smoke test).
"""

from __future__ import annotations

import numpy as np
from tvflow.viz import Check

from ._simulation_demo import SimulationDemo, rms_checks, run_simulation_demo

BEAD_DIAMETER = 3.0
"""[µm] two beads closer than this overlap."""

FINAL_RMS_MAX = 2.0
"""[µm] "at the target": under a bead diameter."""

HISTOGRAM_PATH = "plots/pair_distances"


def _pair_distances(frames: np.ndarray) -> np.ndarray:
    """All pair distances [µm] of frames (K, N, 2), flattened."""
    i, j = np.triu_indices(frames.shape[1], 1)
    return np.linalg.norm(frames[:, i] - frames[:, j], axis=-1).ravel()


def _checks(result, initial, tiny):
    closest = float(result.min_pair_distance)
    return [
        *rms_checks(result, initial, tiny, final_max=FINAL_RMS_MAX, drop=0.9),
        Check(
            f"no two beads overlapped (closest pair ≥ {BEAD_DIAMETER:g} µm, at every frame)",
            closest >= BEAD_DIAMETER,
            f"closest pair {closest:.2f} µm",
        ),
    ]


def _views():
    from tvflow.viz import histogram_view

    return (histogram_view(HISTOGRAM_PATH, "Fig. 2f: pair distances, last 5 steps [µm]"),)


def _plots(rec, result, folder):
    from tvflow.viz import log_histogram, png_histogram

    recs = result.records[-5:]
    if not recs:
        return []
    frames = np.concatenate([np.swapaxes(r.trajectory, 0, 1) for r in recs])
    d = _pair_distances(frames)
    bins = np.arange(0.0, max(60.0, float(d.max()) + 2.0), 1.0)
    if rec is not None:
        log_histogram(rec, HISTOGRAM_PATH, d, bins=bins)
    if folder is None:
        return []
    f = png_histogram(
        folder / "tvflow-grid3x3-repulsion-pair-distances.png",
        d,
        bins=bins,
        xlabel="pair distance [µm]",
        title="Fig. 2f: pair distances over the last 5 steps",
    )
    return [f] if f else []


DEMO = SimulationDemo(
    name="grid3x3-repulsion",
    figure="Fig. 2e/f",
    description="nine random particles approach a dense 3 × 3 grid with Lennard-Jones pair "
    "repulsion in the objective (2d = 8.8 µm), so that no two beads ever overlap",
    tiny_steps=6,
    checks=_checks,
    plots=_plots,
    views=_views,
)


def main(argv: list[str] | None = None) -> int:
    return run_simulation_demo(DEMO, argv)


if __name__ == "__main__":
    raise SystemExit(main())
