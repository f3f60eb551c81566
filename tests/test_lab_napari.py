"""The napari plugin, headless (pytest-qt and napari's `make_napari_viewer`): place 9
targets, start, converge, move one, stop.

napari draws with OpenGL. Headless, that needs a virtual X display: pytest-xvfb (the test
extra) starts Xvfb where it is installed (`.ci/run` installs it with the other system
libraries Qt needs); without one Qt runs offscreen, which has no OpenGL, and the test is
skipped with the reason."""

from __future__ import annotations

import os

import numpy as np
import pytest

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
napari = pytest.importorskip("napari", reason="the napari extra is not installed")
pytest.importorskip("pytestqt", reason="pytest-qt is not installed")


def _qt_starts() -> str | None:
    """Why Qt or its OpenGL cannot start here (a missing system library, no platform
    plugin, no display for OpenGL), or None."""
    import subprocess
    import sys

    code = (
        "from qtpy.QtWidgets import QApplication\n"
        "from qtpy.QtGui import QOffscreenSurface, QOpenGLContext\n"
        "app = QApplication([])\n"
        "ctx = QOpenGLContext(); surface = QOffscreenSurface(); surface.create()\n"
        "assert ctx.create() and ctx.makeCurrent(surface), 'no OpenGL context (no display?)'\n"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        return "Qt did not start within 60 s"
    return None if out.returncode == 0 else (out.stderr.strip().splitlines() or ["?"])[-1]


_WHY = _qt_starts()
pytestmark = pytest.mark.skipif(_WHY is not None, reason=f"Qt/OpenGL cannot start: {_WHY}")

GRID = [[x, y] for y in (-6.0, 0.0, 6.0) for x in (-6.0, 0.0, 6.0)]
START = [[x + 1.3, y - 0.4] for x, y in GRID]
CONFIG = f"""
seed = 3
[flow]
velocity_factor = 3.0
[step]
duration = 0.2
[controller]
method = "best-of-batch"
durations = [0.05, 0.1]
window = [-10.0, -10.0, 10.0, 10.0]
max_candidates = 128
batch = 128
[particles]
positions = {START}
[targets]
positions = {GRID}
[model]
mode = "table"
calibrate = "off"
[run]
max_steps = 100000
stop_rms = 0.0
max_stalled_steps = 0
diffusion = 0.005
[hardware]
calibration = "true"
[hardware.sim]
shape = [200, 200]
"""


def test_the_widget_runs_the_loop_to_drawn_targets_and_follows_a_moved_one(
    make_napari_viewer, qtbot, tmp_path
):
    from tvflow.napari import LoopWidget

    cfg = tmp_path / "napari.toml"
    cfg.write_text(CONFIG)
    viewer = make_napari_viewer()
    widget = LoopWidget(viewer, config=str(cfg), hardware="sim", record=str(tmp_path / "r.jsonl"))
    viewer.window.add_dock_widget(widget)
    # place 9 targets (napari order: y, x), a grid shifted by 1 µm from the scenario's
    drawn = np.array(GRID) + np.array([1.0, 0.0])
    widget.targets_layer.data = drawn[:, ::-1]
    widget.start()
    try:
        qtbot.waitUntil(lambda: widget.last_record is not None, timeout=120_000)
        assert widget.image_layer is not None and widget.image_layer.data.shape == (200, 200)

        def converged() -> bool:
            r = widget.last_record
            return r is not None and r.rms <= 1.0

        qtbot.waitUntil(converged, timeout=120_000)
        r = widget.last_record
        np.testing.assert_allclose(np.sort(r.targets, axis=0), np.sort(drawn, axis=0))
        assert len(widget.beads_layer.data) == 9
        assert "RMS" in widget.status.text() and "step" in widget.status.text()
        # move one target 3 µm along x: its bead follows
        moved = drawn.copy()
        moved[4] += [3.0, 0.0]
        widget.targets_layer.data = moved[:, ::-1]

        def followed() -> bool:
            rec = widget.last_record
            if rec is None or not np.any(np.all(np.isclose(rec.targets, moved[4]), axis=1)):
                return False
            i = int(np.flatnonzero(np.all(np.isclose(rec.targets, moved[4]), axis=1))[0])
            return float(np.linalg.norm(rec.positions[i] - moved[4])) <= 1.0

        qtbot.waitUntil(followed, timeout=120_000)
    finally:
        widget.stop(wait=60.0)
    qtbot.waitUntil(lambda: widget.summary is not None, timeout=30_000)
    assert not widget.running
    assert widget.summary.stop_reason == "cancelled" and widget.error is None
    # The view kept up with the loop (newest record only, no backlog): it shows the last step.
    assert widget.last_record.step == widget.summary.steps - 1
    assert (tmp_path / "r.jsonl").read_text().splitlines()[-1].startswith('{"type": "end"')
