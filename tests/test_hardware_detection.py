"""Detection against the exact ground truth of rendered frames (trackpy style: the
positions are matched independently of their order)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from tvflow.hardware import (
    Affine2D,
    Detection,
    DetectionSettings,
    Detector,
    HardwareValueError,
    SimCameraSettings,
    SimMicroscope,
    detect,
)


def _spread(rng, count, half, min_distance):
    out = []
    while len(out) < count:
        p = rng.uniform(-half, half, 2)
        if all(np.hypot(*(p - q)) >= min_distance for q in out):
            out.append(p)
    return np.array(out)


def _match(truth, found):
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    r, c = linear_sum_assignment(d)
    return r, c, d[r, c]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_detection_within_20_nm_of_ground_truth(seed):
    rng = np.random.default_rng(seed)
    shape = (384, 448)
    # A camera that is slightly rotated and not centred: the affine must carry that.
    cam_map = Affine2D.similarity(0.162, math.radians(2.5), (-30.0, -27.0))
    truth0 = _spread(rng, 12, 24.0, 6.0) + np.array([6.0, 4.0])
    scope = SimMicroscope(
        truth0,
        diffusion=0.0,
        seed=seed,
        camera=SimCameraSettings(shape=shape),
        camera_to_sample=cam_map,
    )
    scope.camera.start()
    worst = 0.0
    for _ in range(4):
        frame = scope.camera.snap()
        det = detect(frame, calibration=scope.true_calibration, expected_count=len(truth0))
        assert isinstance(det, Detection)
        assert det.count == len(truth0) and det.ok, det.warnings
        _, _, err = _match(scope.camera.last_truth, det.positions)
        worst = max(worst, float(err.max()))
        # px and µm agree through the calibration
        np.testing.assert_allclose(cam_map.apply(det.pixels), det.positions, atol=1e-12)
    assert worst <= 0.020, f"worst detection error {worst * 1e3:.1f} nm"


def test_detection_time_per_frame_is_reported():
    scope = SimMicroscope(
        _spread(np.random.default_rng(5), 9, 60.0, 8.0), diffusion=0.0, seed=5
    )  # full 1024 x 1024 frame
    scope.camera.start()
    frame = scope.camera.snap()
    detect(frame, calibration=scope.true_calibration)  # warm up cv2
    t0 = time.perf_counter()
    det = detect(frame, calibration=scope.true_calibration, expected_count=9)
    wall_ms = (time.perf_counter() - t0) * 1e3
    assert det.count == 9
    assert 0 < det.elapsed_ms <= wall_ms + 1.0
    print(f"\ndetection on 1024x1024: {det.elapsed_ms:.1f} ms")


def test_merged_beads_are_reported_and_split():
    truth = np.array([[-10.0, 0.0], [-7.2, 0.4], [10.0, 5.0], [12.0, -12.0]])
    scope = SimMicroscope(truth, diffusion=0.0, seed=3, camera=SimCameraSettings(shape=(256, 256)))
    scope.camera.start()
    frame = scope.camera.snap()
    det = detect(frame, calibration=scope.true_calibration, expected_count=4)
    assert det.count == 4
    assert det.merged.sum() == 2
    assert any("merged" in w for w in det.warnings)
    _, c, err = _match(truth, det.positions)
    assert err[2:].max() < 0.02  # the separate ones are exact
    assert err[:2].max() < 0.3  # the split pair is close
    assert det.merged[c[:2]].all()
    unsplit = detect(
        frame,
        calibration=scope.true_calibration,
        expected_count=4,
        settings=DetectionSettings(split_merged=False),
    )
    assert unsplit.count == 3 and unsplit.missing == 1
    assert any("missing beads: found 3 of 4" in w for w in unsplit.warnings)


def test_missing_and_clipped_beads_are_reported():
    # 256 px * 0.162 = 41.5 µm field: one bead outside, one on the edge.
    truth = np.array([[0.0, 0.0], [8.0, -6.0], [60.0, 0.0], [-20.9, 3.0]])
    scope = SimMicroscope(truth, diffusion=0.0, seed=4, camera=SimCameraSettings(shape=(256, 256)))
    scope.camera.start()
    det = Detector(scope.true_calibration, expected_count=4).detect(scope.camera.snap())
    assert det.count == 3 and det.missing == 1
    assert det.clipped.sum() == 1
    assert any("clipped" in w for w in det.warnings)
    assert any("missing" in w for w in det.warnings)


def test_empty_frame_and_no_calibration():
    scope = SimMicroscope(
        np.empty((0, 2)), diffusion=0.0, seed=0, camera=SimCameraSettings(shape=(64, 64))
    )
    scope.camera.start()
    det = detect(scope.camera.snap(), expected_count=2)
    assert det.count == 0 and det.positions.shape == (0, 2) and det.missing == 2
    assert not det.ok


def test_detection_refuses_bad_input():
    with pytest.raises(HardwareValueError, match="uint16"):
        detect(np.zeros((10, 10), dtype=np.float32))
    with pytest.raises(HardwareValueError, match="uint16"):
        detect(np.zeros(10, dtype=np.uint16))
    with pytest.raises(HardwareValueError, match="calibration"):
        detect(np.zeros((10, 10), dtype=np.uint16), calibration="px")
    with pytest.raises(HardwareValueError, match="background_factor"):
        DetectionSettings(background_factor=0.5)
