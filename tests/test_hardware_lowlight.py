"""Detection in low light, on touching and on motion-blurred beads: against the exact
ground truth of rendered frames, and against trackpy (Crocker–Grier with a bandpass) as a
peer on the same frames (no timing assertions; benchmarks/detection.py times them)."""

from __future__ import annotations

import numpy as np
import pytest
from lowlight_frames import Case, compare
from tvflow.hardware import (
    DetectionSettings,
    HardwareValueError,
    Prefilter,
    SimCameraSettings,
    SimMicroscope,
    detect,
)

# 1 ms exposure: ~100 e⁻/px over 10 e⁻ of background; a third of it; touching; blurred.
BAR_CASES = [
    Case(100.0),
    Case(100.0 / 3),
    Case(100.0, pair=3.1),
    Case(100.0 / 3, pair=3.05),
    Case(100.0 / 3, blur=1.5),
]


@pytest.mark.parametrize("case", BAR_CASES, ids=lambda c: c.name)
def test_low_light_recall_and_error_against_truth_and_trackpy(case):
    pytest.importorskip("trackpy")
    r = compare(case, frames=2, seed=1)
    tv, tp = r["tvflow"], r["trackpy"]
    assert tv["recall"] >= 0.99, r
    assert tv["false_positives"] == 0, r
    assert tv["rmse_nm"] <= 1.5 * tp["rmse_nm"], r
    assert tv["rmse_nm"] <= 60.0, r


@pytest.mark.parametrize("case", [Case(30.0, exposure=0.01), Case(100.0, exposure=0.01)])
def test_dim_beads_over_bright_background_are_found(case):
    # 30 e⁻/px over 100 e⁻: 2.6 σ per pixel, where thresholding pixels found none.
    r = compare(case, frames=2, seed=2, peer=False)["tvflow"]
    assert r["recall"] >= 0.99 and r["false_positives"] == 0, r
    assert r["rmse_nm"] <= 80.0, r


def test_the_unfiltered_detector_is_still_available_and_fails_in_low_light():
    from lowlight_frames import calibration, frame, match

    case = Case(30.0, exposure=0.01)
    image, truth = frame(case, np.random.default_rng(3))
    old = detect(
        image,
        calibration=calibration(case.shape),
        settings=DetectionSettings(prefilter=Prefilter.NONE),
    )
    assert match(truth, old.positions)[0] < len(truth) // 2
    with pytest.raises(HardwareValueError, match="prefilter"):
        DetectionSettings(prefilter="bandpass")


def test_a_scan_during_the_exposure_blurs_the_beads_along_their_motion():
    # A bead on the scan path moves ~3.5 µm/s (paper model, v = 1): a 0.4 s exposure
    # smears it over ~1.4 µm along -x. Detection sees the exposure-averaged position.
    from tvflow.hardware import ScanProgram

    start = np.array([[0.0, 0.0], [0.0, 12.0]])
    scope = SimMicroscope(
        start, diffusion=0.0, seed=0, camera=SimCameraSettings(shape=(256, 256)), exposure=0.4
    )
    cam = scope.camera
    cam.start()
    cam.snap()
    assert scope.sample.exposure_positions(scope.clock.now(), 0.4, 8).shape == (2, 1, 2)
    scope.scanner.apply(ScanProgram.from_path([0.0, 0.0, 0.0], duration=1.0))
    scope.clock.sleep(0.5)
    blurred = cam.snap()
    end, mean = cam.last_truth, cam.last_exposure_truth
    smear = end[0] - mean[0]
    assert smear[0] < -0.5 and abs(smear[1]) < 0.05, smear  # moving along -x
    det = detect(blurred, calibration=scope.true_calibration, expected_count=2)
    found = det.positions[np.argsort(det.positions[:, 1])]
    np.testing.assert_allclose(found, mean, atol=0.03)
    assert np.linalg.norm(found[0] - end[0]) > 0.4  # ... not where the bead ended
