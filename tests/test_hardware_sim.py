"""The simulated microscope: the true model, diffusion, clocks, rendering, seeding."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from tvflow.hardware import (
    Affine2D,
    Calibration,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
    VirtualClock,
)
from tvflow.kernels import FlowModel, FlowParams

SMALL = SimCameraSettings(shape=(96, 96))
START = np.array([[0.5, 0.3], [3.0, -2.0], [-9.0, 6.0], [25.0, 0.0]])


def _scope(**kw) -> SimMicroscope:
    kw.setdefault("diffusion", 0.0)
    kw.setdefault("camera", SMALL)
    return SimMicroscope(START, **kw)


def _reference(params, positions, program, scans):
    model = FlowModel(
        dataclasses.replace(
            params,
            scan_length=program.length,
            amplitude=program.amplitude,
            peak_temperature_rise=params.peak_temperature_rise * program.power,
        ),
        mode="table",
    )
    return model.trajectories(positions, program.path[None], scan_count=scans)[0]


def test_still_without_scans_or_diffusion():
    scope = _scope()
    scope.clock.sleep(10.0)
    scope.camera.start()
    scope.camera.snap()
    np.testing.assert_array_equal(scope.positions, START)


@pytest.mark.parametrize("velocity_factor", [1.0, 0.8])
def test_a_program_applies_the_true_model_scan_by_scan(velocity_factor):
    true = FlowParams(velocity_factor=velocity_factor)
    scope = _scope(params=true, substep=0.013)  # many chunks: the map composes exactly
    prog = ScanProgram((0.0, 0.0), 0.6, duration=0.25)
    scope.scanner.apply(prog)
    assert scope.scanner.wait()
    want = _reference(true, START, prog, prog.scan_count)
    np.testing.assert_allclose(scope.positions, want, atol=1e-9)
    assert scope.sample.scans_applied == prog.scan_count == 500
    # The particle on the path moved against the scan direction, by v × the model.
    step = scope.positions[0] - START[0]
    assert step @ prog.direction < -0.5 * velocity_factor


def test_blanking_mid_program_stops_the_scans_where_they_are():
    scope = _scope()
    prog = ScanProgram((1.0, 0.0), 0.0, duration=1.0)
    scope.scanner.apply(prog)
    scope.clock.sleep(0.25)
    scope.scanner.blank()
    scope.clock.sleep(1.0)
    assert scope.sample.scans_applied == 500
    np.testing.assert_allclose(
        scope.positions, _reference(scope.params, START, prog, 500), atol=1e-9
    )


def test_power_scales_the_temperature_rise():
    scope = _scope()
    prog = ScanProgram((0.0, 0.0), 0.0, duration=0.1, power=0.5, amplitude="constant")
    scope.scanner.apply(prog)
    scope.scanner.wait()
    full = _reference(scope.params, START, dataclasses.replace(prog, power=1.0), 200)
    np.testing.assert_allclose(
        scope.positions, _reference(scope.params, START, prog, 200), atol=1e-9
    )
    moved, moved_full = scope.positions - START, full - START
    assert np.linalg.norm(moved[0]) == pytest.approx(0.25 * np.linalg.norm(moved_full[0]), rel=0.05)


def test_diffusion_statistics():
    rng = np.random.default_rng(0)
    start = rng.uniform(-500, 500, (4000, 2))
    # Free Brownian statistics of 4000 beads: points (contacts take at most 1000).
    scope = SimMicroscope(start, diffusion=0.05, seed=3, camera=SMALL, excluded_volume=False)
    scope.clock.sleep(2.0)
    d = scope.positions - start
    msd_axis = np.mean(d**2, axis=0)
    np.testing.assert_allclose(msd_axis, 2 * 0.05 * 2.0, rtol=0.08)
    assert abs(d.mean()) < 0.02


def test_diffusion_acts_during_scans_too():
    far = np.random.default_rng(1).uniform(300, 400, (2000, 2))  # the flow is ~1e-7 µm here
    scope = SimMicroscope(
        far, diffusion=0.05, seed=4, camera=SMALL, substep=0.1, excluded_volume=False
    )
    scope.scanner.calibration = Calibration(
        scope.true_camera_to_sample, scope.true_sample_to_drive, (-9, -9), (9, 9)
    )
    scope.scanner.apply(ScanProgram((0.0, 0.0), 0.0, duration=1.0))
    scope.scanner.wait()
    msd = np.mean((scope.positions - far) ** 2)
    assert msd == pytest.approx(2 * 0.05 * 1.0, rel=0.1)


def test_seeded_runs_repeat_exactly_and_differ_by_seed():
    def run(seed):
        scope = SimMicroscope(START, diffusion=0.01, seed=seed, camera=SMALL)
        scope.camera.start()
        scope.scanner.apply(ScanProgram((0, 0), 1.0, duration=0.2))
        scope.scanner.wait()
        frame = scope.camera.snap()
        return scope.positions, frame.image

    (p1, f1), (p2, f2), (p3, _) = run(5), run(5), run(6)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(f1, f2)
    assert not np.array_equal(p1, p3)


def test_real_time_clock_takes_real_time():
    scope = _scope(clock="real")
    t0 = time.monotonic()
    scope.scanner.apply(ScanProgram((0, 0), 0.0, duration=0.15))
    assert not scope.scanner.idle
    assert scope.scanner.wait(timeout=2.0)
    assert 0.14 <= time.monotonic() - t0 < 1.5
    assert scope.sample.scans_applied == 300


def test_virtual_clock_runs_as_fast_as_possible():
    scope = _scope(clock=VirtualClock())
    t0 = time.monotonic()
    scope.scanner.apply(ScanProgram((0, 0), 0.0, duration=30.0))
    scope.scanner.wait()
    assert scope.clock.now() == pytest.approx(30.0)
    assert time.monotonic() - t0 < 20.0


def test_a_wrong_calibration_lands_the_beam_off_target():
    scope = _scope()
    true = scope.true_calibration
    shifted = Calibration(
        true.camera_to_sample,
        true.sample_to_drive.then(Affine2D(((1, 0, 0.1), (0, 1, 0.0)))),
        true.drive_low,
        true.drive_high,
    )
    scope.scanner.calibration = shifted
    prog = ScanProgram((2.0, 3.0), 0.3, duration=0.01)
    actual = scope.scanner.actual_path(prog)
    expected_centre = true.from_drive(shifted.to_drive(np.array([2.0, 3.0])))
    np.testing.assert_allclose(actual[:2], expected_centre, atol=1e-9)
    assert np.linalg.norm(actual[:2] - [2.0, 3.0]) == pytest.approx(0.1 / 0.1, rel=0.01)
    assert actual[2] == pytest.approx(0.3, abs=1e-9)


def test_rendered_frame_statistics():
    settings = SimCameraSettings(
        shape=(200, 200), background=100.0, bead_signal=1000.0, read_noise=2.0, offset=100.0
    )
    scope = SimMicroscope(np.array([[0.0, 0.0]]), diffusion=0.0, seed=2, camera=settings)
    scope.camera.start()
    img = scope.camera.snap().image.astype(float)
    corner = img[:40, :40]
    assert corner.mean() == pytest.approx(200.0, abs=1.0)  # offset + background
    assert corner.std() == pytest.approx(math.sqrt(100 + 4), rel=0.1)  # shot + read noise
    centre = img[95:105, 95:105]  # the bead sits at the image centre
    assert centre.mean() == pytest.approx(1200.0, rel=0.03)
    assert scope.camera.last_truth.shape == (1, 2)


def test_exposure_scales_the_signal():
    scope = SimMicroscope(
        np.empty((0, 2)),
        diffusion=0.0,
        seed=2,
        camera=SimCameraSettings(shape=(64, 64), read_noise=0.0),
    )
    scope.camera.start()
    scope.camera.exposure = 0.02
    assert scope.camera.snap().image.mean() == pytest.approx(100 + 200, rel=0.01)


@pytest.mark.parametrize("exact", [False, True], ids=["gaussian-approx", "poisson"])
@pytest.mark.parametrize("background", [5.0, 400.0], ids=["dim", "bright"])
def test_shot_noise_mean_and_variance(exact, background):
    settings = SimCameraSettings(
        shape=(256, 256),
        background=background,
        read_noise=1.5,
        offset=100.0,
        exact_shot_noise=exact,
    )
    scope = SimMicroscope(np.empty((0, 2)), diffusion=0.0, seed=9, camera=settings)
    scope.camera.start()
    img = scope.camera.snap().image.astype(float)
    se = np.sqrt((background + 2.25) / img.size)
    assert img.mean() == pytest.approx(100.0 + background, abs=5 * se)
    # var = λ + read² + 1/12 (rounding to ADU)
    assert img.var() == pytest.approx(background + 1.5**2 + 1 / 12, rel=0.03)
