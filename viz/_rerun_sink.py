"""`RerunSink`: the step loop as a live rerun recording (the entity paths, a contract, are
listed in `tvflow.viz._rerun_style`).

Three front ends share the logging primitives of `RerunSink`:
- `RerunSink` itself is a `tvflow.engine` `Sink` (the `Runner`: `tvflow simulate`,
  `tvflow replay`), with camera frames where the records carry them;
- `RerunRigSink` is the same for a rig (`tvflow run`): particles are the tracked positions;

rerun is imported lazily: importing `tvflow.engine` never imports it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from tvflow.core import count, finite_real

from ._rerun_style import (
    ARROW_COLOR,
    ASSIGNMENT_COLOR,
    BEAD_RADIUS,
    CANDIDATE_COLOR,
    DEFAULT_HALF_LENGTH,
    METRICS,
    NORMAL_ENDS,
    PATH_COLOR,
    SCALE_COLOR,
    STEP_TIMELINE,
    STUCK_COLOR,
    TARGET_COLOR,
    TIME_TIMELINE,
    WINDOW_COLOR,
    binned,
    binned_pixel_to_sample,
    brightness_range,
    default_blueprint,
    jpeg_bytes,
    particle_colors,
    path_segment,
    predicted_strips,
    scan_paths,
    to_uint8,
    view_bounds,
)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """A camera image and where it lies in the sample.

    Attributes:
        image: the frame, 2-D array (height, width), any numeric dtype.
        pixel_to_sample: 2 × 3 affine matrix [µm]: (x, y) = A @ (column, row, 1).
    """

    image: np.ndarray
    pixel_to_sample: np.ndarray


class RerunSink:
    """Logs a run to an explicit `rerun.RecordingStream`; a `tvflow.engine` `Sink`.

    Args:
        recording: where to log (never the global recording).
        bead_radius: drawn radius of particles and targets [µm].
        log_candidates: how many evaluated candidate paths to draw per step at
            `scan/candidates` (0 = none). Needs decisions that carry `candidate_paths`
            (k, 3); others log an empty row there.
        frame_source: called at every step; returns the `CameraFrame` the decision was made
            on, or None. Logged to `camera/image`.
        send_blueprint: send `default_blueprint` at the start of the run.
        extra_views: passed to `default_blueprint`.
        max_image_side: frames are binned down to at most this many pixels a side [px].
    """

    def __init__(
        self,
        recording,
        *,
        bead_radius: float = BEAD_RADIUS,
        log_candidates: int = 0,
        frame_source: Callable[[], CameraFrame | None] | None = None,
        send_blueprint: bool = True,
        extra_views: Sequence = (),
        max_image_side: int = 512,
    ) -> None:
        if recording is None:
            raise ValueError("RerunSink needs a rerun.RecordingStream, got None")
        self.recording = recording
        self.bead_radius = finite_real("bead_radius", bead_radius, lo=0, lo_open=True, unit="µm")
        self.log_candidates = count("log_candidates", log_candidates)
        self.frame_source = frame_source
        self.send_blueprint = send_blueprint
        _load_rerun(blueprint=send_blueprint)
        self.extra_views = tuple(extra_views)
        self.max_image_side = int(max_image_side)
        self.half_length = 0.0
        self.steps_logged = 0
        self._stuck_shown = False
        self._t0 = 0.0
        self._image_scale: tuple[float, float] | None = None
        self._image_placed = False
        self._stage: int | None = None

    # -- tvflow.engine Sink protocol ---------------------------------------------------
    def on_start(self, start) -> None:
        """Static styles and targets, and the default blueprint (from a `RunStart`)."""
        half = start.half_length
        self._t0 = float(getattr(start, "time", 0.0) or 0.0)
        self.log_start(
            start.targets,
            start.positions,
            half_length=half if math.isfinite(half) else DEFAULT_HALF_LENGTH,
            window=start.window,
        )

    def _particles(self, record) -> np.ndarray:
        """What `particles` shows: the true positions (where known)."""
        return record.positions

    def on_step(self, record) -> None:
        """One row per per-step entity (from a `StepRecord`)."""
        d = record.decision
        frame = None
        if record.frame is not None and record.pixel_to_sample is not None:
            frame = CameraFrame(record.frame, record.pixel_to_sample)
        elif self.frame_source is not None:
            frame = self.frame_source()
        path = d.path if record.applied else None
        self.log_step(
            step=record.step,
            time=record.time - self._t0,
            positions=self._particles(record),
            goals=record.targets,
            path=scan_paths(d) if path is not None else None,
            predicted=predicted_strips(record.predicted_trajectory, record.observed, d)
            if path is not None
            else [],
            candidates=getattr(d, "candidate_paths", None),
            frame=frame,
            metrics={
                "rms": record.rms,
                "objective": record.objective,
                "path_distance": record.path_distance,
                "min_pair_distance": record.min_pair_distance,
                "decision_ms": record.decision_ms,
                "candidates": getattr(d, "candidates_evaluated", None),
                "velocity_factor": getattr(record, "velocity_factor", None),
                "velocity_factor_sd": getattr(record, "velocity_factor_sd", None),
            },
        )
        goal = getattr(record, "goal", None)
        if goal is not None:
            self.log_goal(goal, targets=record.targets)
        stuck = tuple(getattr(record, "stuck", ()) or ())
        if stuck or self._stuck_shown:
            self.log_stuck(self._particles(record), stuck)

    def _log_styles(self, r: float) -> None:
        """Static styles of the entities drawn only when needed (`stuck`)."""
        import rerun as rr

        style = rr.Points2D.from_fields(
            radii=1.4 * r, colors=STUCK_COLOR, show_labels=True, draw_order=39.0
        )
        self.recording.log("stuck", style, static=True)

    def log_stuck(self, positions, stuck) -> None:
        """`stuck`: a red halo and a label "stuck i" on each bead found stuck (on the
        current step's time; an empty row once none is left)."""
        import rerun as rr

        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)[list(stuck)]
        self.recording.log(
            "stuck",
            rr.Points2D.from_fields(positions=pos, labels=[f"stuck {i}" for i in stuck]),
        )
        self._stuck_shown = bool(stuck)

    def log_goal(self, goal, *, targets) -> None:
        """`targets/placed` (the placed pattern, else this step's targets) and a `stages`
        line where the stage changes, from a `GoalRecord` (on the current step's time)."""
        import rerun as rr

        placed = np.asarray(goal.placed if len(goal.placed) else targets, dtype=np.float64)
        self.recording.log(
            "targets/placed",
            rr.Points2D.from_fields(
                positions=placed.reshape(-1, 2), radii=self.bead_radius, colors=TARGET_COLOR
            ),
        )
        if goal.stage != self._stage:
            self.recording.log("stages", rr.TextLog(f"stage {goal.stage}", level="INFO"))
            self._stage = int(goal.stage)

    def on_end(self, summary) -> None:
        """A text summary at `log` (from a `RunSummary`), then flush."""
        overruns = getattr(summary, "overruns", 0)
        error = getattr(summary, "error", None)
        self.log_text(
            f"{summary.stop_reason}: {summary.steps} steps, "
            f"{summary.stalled_steps} without a scan, final RMS {summary.final_rms:.3g} µm, "
            f"closest pair {summary.min_pair_distance:.3g} µm, {overruns} overrun(s), "
            f"{summary.sim_time:.1f} s on the plant's clock, {summary.wall_time:.1f} s wall"
            + (f" ({error})" if error else ""),
            warn=summary.stop_reason not in NORMAL_ENDS,
        )

    # -- logging primitives ------------------------------------------------------------
    def log_start(self, targets, positions, *, half_length: float, window=None) -> None:
        """Static styles and `targets`, and the blueprint.

        Args:
            targets: target positions [µm], shape (N, 2).
            positions: initial positions [µm], shape (N, 2) (for the view bounds).
            half_length: l, half the scan path length [µm].
            window: (xmin, ymin, xmax, ymax) [µm] where path centres are drawn from, or
                None; drawn faintly at `scan/window`, and the view shows all of it.
        """
        import rerun as rr

        rec = self.recording
        targets = np.asarray(targets, dtype=np.float64).reshape(-1, 2)
        self.half_length = float(half_length)
        n = len(targets)
        colors = particle_colors(n)
        r = self.bead_radius
        corners = []
        if window is not None:
            x0, y0, x1, y1 = (float(v) for v in window)
            corners = [np.array([[x0, y0], [x1, y1]])]
            rec.log(
                "scan/window",
                rr.Boxes2D(
                    mins=[x0, y0],
                    sizes=[x1 - x0, y1 - y0],
                    radii=0.25,
                    colors=WINDOW_COLOR,
                    draw_order=1.0,
                ),
                static=True,
            )
        bounds = view_bounds(positions, targets, *corners, margin=8.0)
        if self.send_blueprint:
            rec.send_blueprint(default_blueprint(bounds=bounds, extra_views=self.extra_views))
        self._log_scale_bar(bounds)
        rec.log(
            "targets",
            rr.Points2D(targets, radii=r, colors=TARGET_COLOR, draw_order=10.0),
            static=True,
        )
        rec.log(
            "particles",
            rr.Points2D.from_fields(radii=r, colors=colors, draw_order=40.0),
            static=True,
        )
        self._log_styles(r)
        rec.log(
            "assignment",
            rr.LineStrips2D.from_fields(radii=0.2, colors=ASSIGNMENT_COLOR, draw_order=15.0),
            static=True,
        )
        rec.log(
            "scan/path",
            rr.LineStrips2D.from_fields(radii=0.6, colors=PATH_COLOR, draw_order=30.0),
            rr.Arrows2D.from_fields(radii=0.5, colors=ARROW_COLOR, draw_order=31.0),
            static=True,
        )
        traj_colors = np.column_stack([colors, np.full(n, 170, dtype=np.uint8)])
        rec.log(
            "scan/trajectories",
            rr.LineStrips2D.from_fields(radii=0.3, colors=traj_colors, draw_order=20.0),
            static=True,
        )
        if self.log_candidates:
            rec.log(
                "scan/candidates",
                rr.LineStrips2D.from_fields(radii=0.15, colors=CANDIDATE_COLOR, draw_order=5.0),
                static=True,
            )
        for key, (name, color) in METRICS.items():
            style = (
                rr.SeriesPoints(names=name, colors=color, markers="circle", marker_sizes=2.5)
                if key == "path_distance"
                else rr.SeriesLines(names=name, colors=color, widths=2.0)
            )
            rec.log(f"metrics/{key}", style, static=True)

    def _log_scale_bar(self, bounds) -> None:
        """A static bar of a round length near the view's lower-left corner, labelled."""
        import rerun as rr

        (x0, x1), (_, y1) = bounds
        span = x1 - x0
        length = next((v for v in (50.0, 20.0, 10.0, 5.0, 2.0, 1.0) if v <= span / 5), span / 5)
        # The 2-D view's +y points down: the lower-left corner is (x0, y1).
        a = np.array([x0 + 0.09 * span, y1 - 0.09 * span])
        b = a + np.array([length, 0.0])
        self.recording.log(
            "scale_bar",
            rr.LineStrips2D(
                [[a, b]], radii=0.5, colors=SCALE_COLOR, labels=f"{length:g} µm", show_labels=True
            ),
            static=True,
        )

    def log_step(
        self,
        *,
        step: int,
        time: float,
        positions,
        goals,
        path,
        predicted=(),
        candidates=None,
        frame: CameraFrame | None = None,
        metrics=None,
    ) -> None:
        """One row on every per-step entity.

        Args:
            step: the step index.
            time: the sample's clock at the observation [s].
            positions: particle positions [µm], shape (N, 2), in a stable particle order.
            goals: each particle's assigned target [µm], shape (N, 2).
            path: the applied scan path [cx µm, cy µm, θ rad], shape (3,), or every path
                of a multi-segment program, shape (K, 3); None when stalled.
            predicted: per-particle predicted strips [µm], each shape (K, 2).
            candidates: candidate paths (k, 3) to subsample, or None.
            frame: the camera frame, or None.
            metrics: metrics/<key> values, keys of `METRICS` (missing ones are NaN).
        """
        import rerun as rr

        rec = self.recording
        rec.set_time(STEP_TIMELINE, sequence=int(step))
        rec.set_time(TIME_TIMELINE, duration=float(time))
        pos = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        rec.log("particles", rr.Points2D.from_fields(positions=pos))
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 2)
        rec.log("assignment", rr.LineStrips2D.from_fields(strips=np.stack([pos, goals], axis=1)))
        if path is None:
            segment = np.zeros((0, 2, 2))
            origins = vectors = np.zeros((0, 2))
        else:
            # One row per segment of the step's program (issue 11: several paths a period).
            segment = np.stack(
                [path_segment(q, self.half_length) for q in np.asarray(path).reshape(-1, 3)]
            )
            # The arrow covers the middle half of the segment, pointing along the scan.
            origins = 0.75 * segment[:, 0] + 0.25 * segment[:, 1]
            vectors = 0.5 * (segment[:, 1] - segment[:, 0])
        rec.log(
            "scan/path",
            rr.LineStrips2D.from_fields(strips=list(segment)),
            rr.Arrows2D.from_fields(origins=origins, vectors=vectors),
        )
        rec.log(
            "scan/trajectories",
            rr.LineStrips2D.from_fields(
                strips=[np.asarray(s, dtype=np.float64) for s in predicted]
            ),
        )
        if self.log_candidates:
            strips = (
                []
                if candidates is None
                else [
                    path_segment(c, self.half_length)
                    for c in np.asarray(candidates).reshape(-1, 3)[: self.log_candidates]
                ]
            )
            rec.log("scan/candidates", rr.LineStrips2D.from_fields(strips=strips))
        if frame is not None:
            self.log_frame(frame)
        metrics = metrics or {}
        for key in METRICS:
            value = metrics.get(key)
            rec.log(f"metrics/{key}", rr.Scalars(math.nan if value is None else float(value)))
        self.steps_logged += 1

    def log_text(self, text: str, *, warn: bool = False) -> None:
        """A line at `log` (at the current time), then flush."""
        import rerun as rr

        self.recording.log("log", rr.TextLog(text, level="WARN" if warn else "INFO"))
        self.recording.flush()

    def log_frame(self, frame: CameraFrame) -> None:
        """Log one camera frame at `camera/image` (binned, scaled to 8 bits, JPEG)."""
        import rerun as rr

        img, b = binned(frame.image, self.max_image_side)
        if self._image_scale is None:  # fixed for the run, so brightness does not flicker
            self._image_scale = brightness_range(img)
        u8 = to_uint8(img, *self._image_scale)
        if not self._image_placed:
            m, t = binned_pixel_to_sample(frame.pixel_to_sample, b)
            self.recording.log(
                "camera/image",
                rr.Transform3D(
                    translation=[t[0], t[1], 0.0],
                    mat3x3=[[m[0, 0], m[0, 1], 0.0], [m[1, 0], m[1, 1], 0.0], [0.0, 0.0, 1.0]],
                ),
                static=True,
            )
            self._image_placed = True
        self.recording.log(
            "camera/image",
            rr.EncodedImage(contents=jpeg_bytes(u8), media_type="image/jpeg", draw_order=-10.0),
        )


def _load_rerun(*, blueprint: bool) -> None:
    """Build (not log) one of each archetype the sinks log, and load rerun.blueprint.

    rerun loads its modules lazily, on first use: about 0.4 s for the blueprint and as
    much again for the first archetype. Here, at set-up, rather than in the first frame,
    which `tvflow serve` must answer as fast as the rest.
    """
    import rerun as rr

    xy = [[0.0, 0.0]]
    rr.Boxes2D(mins=xy[0], sizes=[1.0, 1.0])
    rr.Points2D(xy)
    rr.LineStrips2D([[*xy, [1.0, 1.0]]])
    rr.Arrows2D(origins=xy, vectors=xy)
    rr.Scalars(0.0)
    rr.TextLog("")
    if blueprint:
        import rerun.blueprint as rrb

        rrb.Blueprint(rrb.Spatial2DView())


class RerunRigSink(RerunSink):
    """`RerunSink` for a rig (`tvflow run`): `particles` are the tracked positions the
    controller saw (stable bead identities), `camera/image` the frame of each record
    (`StepRecord.frame`, placed by `StepRecord.pixel_to_sample`), `metrics/rms` the true
    RMS where the rig knows it (simulated microscopes), else the tracked one. Predicted
    trajectories are the records' (`RunParams.record_every`). Same options as `RerunSink`.
    """

    def __init__(self, recording, *, record_every: int | None = None, **options) -> None:
        super().__init__(recording, **options)
        self.record_every = record_every

    def _particles(self, record) -> np.ndarray:
        return record.observed
