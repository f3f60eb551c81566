"""`LoopWidget`: start, pause and stop the closed loop from napari; live frames, beads,
scan path and editable targets as layers.

Coordinates: every layer is in sample µm, napari order (y, x). The camera image is placed
there by the frame's own pixel → µm affine.
"""

from __future__ import annotations

import argparse
import math
import threading

import numpy as np
from qtpy.QtCore import QObject, Signal
from qtpy.QtWidgets import QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

DEFAULT_SCENARIO = "grid3x3-approach"


def _napari_affine(pixel_to_sample: np.ndarray) -> np.ndarray:
    """The (col, row, 1) → (x, y) µm affine as napari's (row, col) → (y, x), (3, 3)."""
    a = np.asarray(pixel_to_sample, dtype=np.float64)
    return np.array([[a[1, 1], a[1, 0], a[1, 2]], [a[0, 1], a[0, 0], a[0, 2]], [0.0, 0.0, 1.0]])


class _Bridge(QObject):
    """Carries the loop thread's records to the GUI thread (queued Qt signals)."""

    started = Signal(object)
    step = Signal(object)
    ended = Signal(object)


class _LoopSink:
    """A `Runner` sink in the loop thread: hands the latest record to the GUI thread.

    A loop faster than the GUI draws (a virtual clock, a short period) must not queue a
    backlog of records the GUI works through long after: the sink keeps the newest record
    and signals only when the GUI has taken the last one (`take`), so the view shows the
    loop's present and the end is shown right after the last step."""

    def __init__(self, bridge: _Bridge) -> None:
        self.bridge = bridge
        self._lock = threading.Lock()
        self._latest = None

    def on_start(self, start) -> None:
        self.bridge.started.emit(start)

    def on_step(self, record) -> None:
        with self._lock:
            waiting = self._latest is not None
            self._latest = record
        if not waiting:
            self.bridge.step.emit(self)

    def take(self):
        """The newest record not yet shown, or None (GUI thread)."""
        with self._lock:
            record, self._latest = self._latest, None
        return record


class LoopWidget(QWidget):
    """The closed loop as a napari dock widget.

    Args:
        napari_viewer: the viewer (napari passes it).
        config: a scenario name or a `tvflow run` config (scenario + `[hardware]`).
        hardware: "sim" (the simulated microscope) or "nidaq".
        record: also write the JSONL recording here (`tvflow run --record`).
        frames: also write the frames here (`tvflow run --frames`).
        max_steps: the run's step budget (default: the config's).
    """

    def __init__(
        self,
        napari_viewer,
        *,
        config: str = DEFAULT_SCENARIO,
        hardware: str = "sim",
        record: str | None = None,
        frames: str | None = None,
        max_steps: int | None = None,
    ) -> None:
        super().__init__()
        self.viewer = napari_viewer
        self.config = config
        self.hardware = hardware
        self.record = record
        self.frames = frames
        self.max_steps = max_steps
        self.runner = None
        """The running `Runner` (None before start and after the run)."""
        self.last_record = None
        """The last step's `StepRecord` shown."""
        self.summary = None
        """The last run's `RunSummary`."""
        self.error: str | None = None
        self._thread: threading.Thread | None = None
        self._half_length = math.nan
        self._bridge = _Bridge()
        self._bridge.started.connect(self._on_started)
        self._bridge.step.connect(self._on_step_ready)
        self._bridge.ended.connect(self._on_ended)
        self._build_ui()
        self.image_layer = None
        self.beads_layer = napari_viewer.add_points(
            np.zeros((0, 2)), name="beads", size=1.5, face_color="cyan"
        )
        self.path_layer = napari_viewer.add_shapes(
            name="scan path", shape_type="line", edge_color="yellow", edge_width=0.4
        )
        self.targets_layer = napari_viewer.add_points(
            np.zeros((0, 2)), name="targets", size=1.2, face_color="red", symbol="cross"
        )
        self.targets_layer.mode = "add"
        self.targets_layer.events.data.connect(self._on_targets_edited)

    # -- the buttons ---------------------------------------------------------------------
    def _build_ui(self) -> None:
        self.start_button = QPushButton("Start")
        self.pause_button = QPushButton("Pause")
        self.stop_button = QPushButton("Stop")
        self.status = QLabel("stopped")
        self.start_button.clicked.connect(self.start)
        self.pause_button.clicked.connect(self.toggle_pause)
        self.stop_button.clicked.connect(self.stop)
        buttons = QHBoxLayout()
        for b in (self.start_button, self.pause_button, self.stop_button):
            buttons.addWidget(b)
        layout = QVBoxLayout()
        layout.addLayout(buttons)
        layout.addWidget(self.status)
        self.setLayout(layout)

    @property
    def running(self) -> bool:
        """The loop thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def targets_um(self) -> np.ndarray:
        """The targets layer as (x, y) µm, (N, 2)."""
        data = np.asarray(self.targets_layer.data, dtype=np.float64).reshape(-1, 2)
        return data[:, ::-1].copy()

    def start(self) -> None:
        """Run the loop in a thread of its own, with the targets drawn (if any)."""
        if self.running:
            return
        from tvflow import _cmd_run

        parser = argparse.ArgumentParser()
        _cmd_run.add_arguments(parser)
        argv = [self.config, "--hardware", self.hardware, "--quiet", "--no-rerun"]
        if self.max_steps is not None:
            argv += ["--max-steps", str(self.max_steps)]
        if self.record:
            argv += ["--record", self.record]
        if self.frames:
            argv += ["--frames", self.frames]
        args = parser.parse_args(argv)
        drawn = self.targets_um()
        self.error, self.summary, self.last_record = None, None, None

        def keep(runner) -> None:
            if len(drawn) == len(runner.targets):
                runner.set_targets(drawn)
            self.runner = runner

        def loop() -> None:
            try:
                _cmd_run.run(args, extra_sinks=lambda _p: [_LoopSink(self._bridge)], on_runner=keep)
            except Exception as exc:  # shown in the status line
                self.error = f"{type(exc).__name__}: {exc}"
            finally:
                runner, self.runner = self.runner, None
                self._bridge.ended.emit(None if runner is None else runner.summary)

        self._thread = threading.Thread(target=loop, name="tvflow-loop", daemon=True)
        self.status.setText("starting …")
        self._thread.start()

    def toggle_pause(self) -> None:
        """Pause the running loop before its next decision, or go on."""
        runner = self.runner
        if runner is None:
            return
        if runner.paused:
            runner.resume()
            self.pause_button.setText("Pause")
        else:
            runner.pause()
            self.pause_button.setText("Resume")

    def stop(self, *, wait: float | None = None) -> None:
        """Stop the loop before its next decision (laser off); `wait` [s]: join it."""
        runner = self.runner
        if runner is not None:
            runner.cancel()
            runner.resume()
        if wait is not None and self._thread is not None:
            self._thread.join(wait)

    # -- the loop's records, in the GUI thread ------------------------------------------
    def _on_started(self, start) -> None:
        self._half_length = float(start.half_length)
        if len(self.targets_layer.data) == 0:
            with self.targets_layer.events.data.blocker():
                self.targets_layer.data = np.asarray(start.targets)[:, ::-1]

    def _on_step_ready(self, sink: _LoopSink) -> None:
        record = sink.take()
        if record is not None:
            self._on_step(record)

    def _on_step(self, record) -> None:
        self.last_record = record
        if record.frame is not None and record.pixel_to_sample is not None:
            affine = _napari_affine(record.pixel_to_sample)
            if self.image_layer is None:
                self.image_layer = self.viewer.add_image(
                    record.frame, name="camera", affine=affine, colormap="gray"
                )
                self.viewer.layers.move(self.viewer.layers.index(self.image_layer), 0)
            else:
                self.image_layer.data = record.frame
                self.image_layer.affine = affine
        self.beads_layer.data = np.asarray(record.observed)[:, ::-1]
        path = getattr(record.decision, "path", None)
        lines = []
        if record.applied and path is not None and math.isfinite(self._half_length):
            cx, cy, th = (float(v) for v in path)
            d = self._half_length * np.array([math.cos(th), math.sin(th)])
            centre = np.array([cx, cy])
            ends = np.stack([centre - d, centre + d])
            lines.append(ends[:, ::-1])
        self.path_layer.data = []
        if lines:
            self.path_layer.add_lines(lines, edge_color="yellow", edge_width=0.4)
        self.status.setText(
            f"step {record.step}  RMS {record.rms:.3f} µm  decision {record.decision_ms:.1f} ms"
            + ("  (paused)" if self.runner is not None and self.runner.paused else "")
        )

    def _on_ended(self, summary) -> None:
        self.summary = summary
        self.pause_button.setText("Pause")
        if self.error is not None:
            self.status.setText(f"error: {self.error}")
        elif summary is not None:
            self.status.setText(
                f"{summary.stop_reason} after {summary.steps} steps, "
                f"final RMS {summary.final_rms:.3f} µm"
            )

    def _on_targets_edited(self, _event=None) -> None:
        """Hand the edited targets to the running loop (taken at its next step)."""
        runner = self.runner
        if runner is None:
            return
        drawn = self.targets_um()
        if len(drawn) != len(runner.targets):
            self.status.setText(
                f"{len(drawn)} targets drawn, {len(runner.targets)} beads: the loop keeps "
                "its targets until the counts match"
            )
            return
        runner.set_targets(drawn)
