"""A rig stamps its frames for latency compensation (issue 18, item 5): the positions'
time is the middle of the exposure (the camera's timestamp marks its end), and `act`
reports when the scan's waveform started."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hardware_fakes import FakeController
from tvflow.engine import Runner, RunParams
from tvflow.hardware import Detector, RigPlant, RigSettings, SimCameraSettings, SimMicroscope
from tvflow.kernels import FlowParams

TARGETS = np.array([[0.0, 0.0], [12.0, 0.0]])
START = np.array([[-6.0, 4.0], [15.0, -5.0]])


def _plant():
    scope = SimMicroscope(
        START,
        params=FlowParams(velocity_factor=3.0),
        seed=2,
        camera=SimCameraSettings(shape=(320, 320)),
    )
    return scope, RigPlant(
        scope.camera,
        scope.scanner,
        bead_count=len(TARGETS),
        settings=RigSettings(period=0.5),
        detector=Detector(scope.true_calibration),
    )


def test_frames_are_stamped_at_mid_exposure_and_scans_at_their_start():
    scope, plant = _plant()
    plant.start()
    try:
        obs = plant.observe()
        assert obs.frame_time is not None and obs.exposure is not None
        assert obs.positions_time == pytest.approx(obs.frame_time - 0.5 * obs.exposure)
        decision = FakeController(duration=0.3).propose(obs.positions, TARGETS)
        out = plant.act(decision, decision_time=0.01)
        assert out.applied and out.scan_start is not None
        assert out.scan_start == plant.cycle_times.waveform_start
        assert out.scan_start >= obs.frame_time
    finally:
        plant.stop()
        scope.close()


def test_the_summary_gives_the_frames_age():
    scope, plant = _plant()
    params = RunParams(max_steps=3, stop_rms=0.0, max_stalled_steps=0, decision_time=0.01)
    summary = Runner(plant, FakeController(duration=0.3), TARGETS, params=params).run()
    scope.close()
    exposure = scope.camera.exposure
    # the frame is read at the end of its exposure: its positions are half of it old
    assert summary.latency >= 0.5 * exposure * (1 - 1e-9)
    assert math.isfinite(summary.to_dict()["latency_s"])
