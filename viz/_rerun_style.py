"""The look of a tvflow recording: colours, radii, the scan segment's geometry, the view's
bounds, the default blueprint (layout) of the viewer, and what a step draws (the scan
paths, the predicted strips, the camera frame as JPEG).

rerun and OpenCV are imported lazily, inside `default_blueprint` and `jpeg_bytes`.

Entity layout, all positions in sample µm (the 2-D view shows +y downwards, as the
camera image does):

    particles            Points2D   true positions at each observation, radius = bead radius,
                                    one stable colour per particle (index order of the sample)
    targets              Points2D   static, translucent green disks of the bead radius
    targets/placed       Points2D   the placed pattern of each step (runs with a goal beyond
                                    fixed targets: placement, paths, stages), one row a step
    stages               TextLog    "stage k" at the first step and wherever the stage changes
    assignment           LineStrips2D  particle → its assigned target
    scan/path            LineStrips2D + Arrows2D  the chosen segment (length 2l) and the scan
                                    direction; empty when the step is stalled
    scan/trajectories    LineStrips2D  the model's predicted path of every particle over the
                                    step (`RunParams.record_every`; else start → predicted end)
    scan/candidates      LineStrips2D  optional subsample of the candidate paths evaluated
    camera/image         EncodedImage  the frame the decision was made on, where frames exist
    scan/window          Boxes2D    static, the square the path centres are drawn from
    scale_bar            LineStrips2D  static, a labelled bar of round length (10, 20, 50 µm)
    metrics/rms, metrics/objective, metrics/path_distance, metrics/min_pair_distance,
    metrics/decision_ms, metrics/candidates   Scalars
    metrics/velocity_factor, metrics/velocity_factor_sd   Scalars: the model's v after each
                                    step (the online estimate, or the fixed v) and the
                                    standard deviation of the estimate (NaN when fixed)

Every per-step entity gets exactly one row per step, on the `step` sequence timeline and
the `sim_time` duration timeline [s] (the sample's clock: simulated, or the rig's clock).
Styles (radii, colours, series names) are logged once, static.
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Sequence

import numpy as np

BEAD_RADIUS = 1.5
"""Radius of the paper's 3 µm polystyrene beads [µm]."""

DEFAULT_HALF_LENGTH = 7.77
"""l [µm] drawn when a run does not say (the paper's 15.54 µm scan path)."""

NORMAL_ENDS = ("converged", "max-steps", "stalled", "timeout", "cancelled", "end-of-record")
"""Stop reasons that are not a warning (the engine's `NORMAL_ENDS`, as strings)."""

STEP_TIMELINE = "step"
TIME_TIMELINE = "sim_time"

# Paper Fig. 3a: green target circles, magenta scan path, cyan flow arrow.
TARGET_COLOR = (60, 200, 90, 150)
PATH_COLOR = (230, 40, 200, 255)
ARROW_COLOR = (0, 220, 255, 255)
ASSIGNMENT_COLOR = (200, 200, 200, 110)
CANDIDATE_COLOR = (255, 255, 255, 40)
SCALE_COLOR = (230, 230, 230, 255)
WINDOW_COLOR = (110, 110, 130, 120)
STUCK_COLOR = (255, 40, 40, 220)
"""The halo and label of a bead found stuck (`stuck`, issue 19)."""

# Okabe–Ito and Tableau hues, distinct on a dark background; golden-ratio hues beyond.
# Written as the palettes are published: hex codes.
_PALETTE = tuple(
    (int(code[1:3], 16), int(code[3:5], 16), int(code[5:7], 16))
    for code in (
        *("#e69f00", "#56b4e9", "#f0e442", "#d55e00", "#cc79a7", "#009e73"),
        *("#ff7f50", "#9467bd", "#bcbd22", "#17becf", "#ff9896", "#aec7e8"),
    )
)

METRICS: dict[str, tuple[str, tuple[int, int, int]]] = {
    "rms": ("RMS distance to targets [µm]", (86, 180, 233)),
    "objective": ("objective σ", (230, 159, 0)),
    "path_distance": ("scan path → nearest particle [µm]", (230, 40, 200)),
    "min_pair_distance": ("closest pair [µm]", (240, 228, 66)),
    "decision_ms": ("decision time [ms]", (0, 158, 115)),
    "candidates": ("candidates evaluated", (204, 121, 167)),
    "velocity_factor": ("velocity factor v (model)", (213, 94, 0)),
    "velocity_factor_sd": ("± sd of the estimate of v", (160, 160, 160)),
}
"""metrics/<key> → (series name, colour)."""


def particle_colors(count: int) -> np.ndarray:
    """A stable, distinct RGB colour per particle index, uint8 shape (count, 3)."""
    out: list[tuple[int, ...]] = []
    for i in range(count):
        if i < len(_PALETTE):
            out.append(_PALETTE[i])
        else:
            h = (i * 0.618033988749895) % 1.0
            out.append(tuple(int(255 * c) for c in colorsys.hsv_to_rgb(h, 0.65, 0.95)))
    return np.array(out, dtype=np.uint8).reshape(-1, 3)


def path_segment(path, half_length: float) -> np.ndarray:
    """The scan segment's two ends [µm], shape (2, 2), from [cx, cy, θ] and l [µm]."""
    cx, cy, th = (float(v) for v in path)
    u = np.array([math.cos(th), math.sin(th)])
    c = np.array([cx, cy])
    return np.stack([c - half_length * u, c + half_length * u])


def view_bounds(
    *point_sets, margin: float = 12.0
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A square ((x0, x1), (y0, y1)) [µm] around all given (N, 2) point sets, plus a margin."""
    pts = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in point_sets])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    c, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2
    return (c[0] - half, c[0] + half), (c[1] - half, c[1] + half)


def default_blueprint(*, bounds=None, extra_views: Sequence = (), playback_speed: float = 10.0):
    """The default layout: the 2-D sample view left, the time series right.

    Args:
        bounds: ((x0, x1), (y0, y1)) [µm] of the sample view; None = fit the data.
        extra_views: more rerun blueprint views (e.g. a demo's plots), added as the first
            tabs under the time series.
        playback_speed: × real time on the `sim_time` timeline.
    """
    import rerun.blueprint as rrb

    spatial = rrb.Spatial2DView(
        name="sample (µm)",
        origin="/",
        contents=[
            "+ /camera/**",
            "+ /targets",
            "+ /assignment",
            "+ /scan/**",
            "+ /particles",
            "+ /stuck",
            "+ /scale_bar",
        ],
        visual_bounds=None
        if bounds is None
        else rrb.VisualBounds2D(x_range=bounds[0], y_range=bounds[1]),
        background=(16, 16, 20),
    )

    def series(name: str, *keys: str):
        return rrb.TimeSeriesView(
            name=name,
            origin="/metrics",
            contents=[f"+ /metrics/{k}" for k in keys],
            plot_legend=rrb.PlotLegend("RightTop", visible=len(keys) > 1),
            # The whole run, not a window around the time cursor.
            axis_x=rrb.TimeAxis(
                view_range=rrb.TimeRange(
                    start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite()
                )
            ),
        )

    right = [
        series("RMS distance to targets [µm]", "rms"),
        series("objective σ", "objective"),
        rrb.Tabs(
            *extra_views,
            series("distances [µm]", "path_distance", "min_pair_distance"),
            series("decision time [ms]", "decision_ms"),
            series("candidates evaluated", "candidates"),
            series("velocity factor v", "velocity_factor", "velocity_factor_sd"),
        ),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(spatial, rrb.Vertical(*right, row_shares=[2, 1, 2]), column_shares=[3, 2]),
        # Following: a live view tracks the newest step; a saved file opens at its end.
        rrb.TimePanel(
            timeline=TIME_TIMELINE,
            playback_speed=playback_speed,
            play_state="following",
            state="collapsed",
        ),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
    )


def jpeg_bytes(u8: np.ndarray) -> bytes:
    """A uint8 image (H, W) or (H, W, 3) as JPEG bytes (quality 85)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", u8, [int(cv2.IMWRITE_JPEG_QUALITY), 85])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def scan_paths(decision):
    """The decision's scan paths, (K, 3) (every segment), or None when stalled."""
    segments = getattr(decision, "segments", ())
    if decision.path is None:
        return None
    if len(segments) > 1:
        return np.stack([np.asarray(s.path) for s in segments])
    return decision.path


def predicted_strips(trajectory, start, decision):
    """Per-particle (K, 2) strips of the predicted motion over a step [µm].

    The model's trajectory (N, K, 2) where recorded; else the straight line from `start`
    (N, 2) to the decision's predicted positions; nothing for a stalled decision.
    """
    if decision.path is None:
        return []
    if trajectory is not None:
        traj = np.asarray(trajectory, dtype=np.float64)
        if traj.ndim == 3 and traj.shape[1] >= 2:
            return list(traj)
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(getattr(decision, "predicted_positions", None), dtype=np.float64)
    if b.shape != a.shape:
        return []
    return list(np.stack([a, b], axis=1))


def binned(image: np.ndarray, max_side: int) -> tuple[np.ndarray, int]:
    """`image` (H, W) as float32, averaged over b × b pixel blocks so that its longer side
    is at most `max_side`; returns (binned image, b)."""
    img = np.asarray(image, dtype=np.float32)
    b = max(1, math.ceil(max(img.shape) / max_side))
    if b > 1:
        h, w = (img.shape[0] // b) * b, (img.shape[1] // b) * b
        img = img[:h, :w].reshape(h // b, b, w // b, b).mean(axis=(1, 3))
    return img, b


def brightness_range(img: np.ndarray) -> tuple[float, float]:
    """(black level, span) for `to_uint8`: black 3 noise σ below the background median, so
    that the noise (and the beads under their markers) stay visible, up to the brightest
    bead (the 99.99th percentile, at least 20 σ above black)."""
    med = float(np.median(img))
    noise = 1.4826 * float(np.median(np.abs(img - med))) or 1.0
    lo = med - 3.0 * noise
    hi = max(float(np.percentile(img, 99.99)), lo + 20.0 * noise)
    return lo, hi - lo


def to_uint8(img: np.ndarray, lo: float, span: float) -> np.ndarray:
    """A square-root stretch of [lo, lo + span] onto 0 … 255, uint8."""
    return (np.sqrt(np.clip((img - lo) / span, 0.0, 1.0)) * 255.0).astype(np.uint8)


def binned_pixel_to_sample(pixel_to_sample, b: int) -> tuple[np.ndarray, np.ndarray]:
    """The 2 × 2 matrix and translation [µm] that place b-binned pixels where rerun draws
    them: binned pixel j covers original pixels b·j … b·j + b − 1 (centre b·j + (b − 1)/2),
    and rerun draws pixel j from j to j + 1 (centre j + 0.5)."""
    a = np.asarray(pixel_to_sample, dtype=np.float64).reshape(2, 3)
    m = a[:, :2] * b
    return m, a[:, 2] + a[:, :2] @ np.full(2, (b - 1) / 2) - m @ np.full(2, 0.5)
