"""Calibration routines: fit the rig's maps from what its camera sees.

1. camera: image a slide of beads at known sample positions (a grid), detect them in px,
   pair each with its known position (nearest under a rough guess of the map), and fit
   px -> µm;
2. drive: park the beam, at low power, at a grid of drive points; detect the spot, map px
   -> µm with step 1, and fit µm -> V. The safe field is the drive grid's rectangle (what
   was seen), shrunk by `margin`.
"""

from __future__ import annotations

import numpy as np

from ._calibration import Affine2D, AffineFit, Calibration, fit_affine
from ._detect import DetectionSettings, detect
from ._errors import ScannerCalibrationError
from ._validate import count, points, positive

SPOT_SETTINGS = DetectionSettings(
    bead_diameter=2.0, threshold=8.0, min_area_fraction=0.05, split_merged=False
)
"""Detection of the parked laser spot (a Gaussian of σ ≈ 0.6 µm)."""


def grid(count_per_side: int, spacing: float, centre=(0.0, 0.0)) -> np.ndarray:
    """A square grid of points, shape (n², 2), row by row."""
    n = count(count_per_side, "count_per_side", minimum=2)
    d = positive(spacing, "spacing")
    k = (np.arange(n) - (n - 1) / 2) * d
    xx, yy = np.meshgrid(k + centre[0], k + centre[1])
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def calibrate_camera(
    camera,
    slide_um,
    *,
    guess: Affine2D,
    settings: DetectionSettings | None = None,
    match_distance: float | None = None,
) -> AffineFit:
    """Fit camera px -> sample µm from a slide of beads at known positions `slide_um`.

    Args:
        camera: a started `Camera` looking at the slide.
        slide_um: known bead positions [µm], shape (M, 2), M >= 3.
        guess: a rough px -> µm map (nominal pixel size, orientation), good to about
            half the slide spacing, used only to pair detections with slide points.
        match_distance: largest accepted pairing distance [µm] under the guess;
            default: 0.4 × the slide's nearest-neighbour spacing.
    """
    from scipy.optimize import linear_sum_assignment

    known = points(slide_um, "slide_um")
    if match_distance is None:
        gaps = np.linalg.norm(known[:, None, :] - known[None, :, :], axis=2)
        np.fill_diagonal(gaps, np.inf)
        match_distance = 0.4 * float(gaps.min()) if len(known) > 1 else 2.0
    # Detected in px; the guessed map only gives the bead's size in px.
    det = detect(camera.snap(), calibration=guess, settings=settings)
    if det.count < 3:
        raise ScannerCalibrationError(f"camera calibration: found {det.count} beads on the slide")
    guessed = guess.apply(det.pixels)
    d = np.linalg.norm(guessed[:, None, :] - known[None, :, :], axis=2)
    r, c = linear_sum_assignment(d)
    ok = d[r, c] <= match_distance
    if ok.sum() < 3:
        raise ScannerCalibrationError(
            f"camera calibration: only {int(ok.sum())} of {det.count} beads lie within "
            f"{match_distance:g} µm of a slide point under the guessed map"
        )
    return fit_affine(det.pixels[r[ok]], known[c[ok]])


def calibrate_drive(
    camera,
    scanner,
    camera_to_sample: Affine2D,
    drive_points,
    *,
    power: float = 0.05,
    settings: DetectionSettings | None = None,
) -> tuple[AffineFit, np.ndarray]:
    """Fit sample µm -> drive V by parking the beam at `drive_points` [V], shape (K, 2).

    Returns the fit and the spot positions [µm] (K, 2) (NaN where none was seen; those
    points are left out of the fit). The laser is blanked afterwards, whatever happens.
    """
    volts = points(drive_points, "drive_points")
    seen = np.full_like(volts, np.nan)
    try:
        for k, v in enumerate(volts):
            scanner.park(v, power=power)
            det = detect(
                camera.snap(), calibration=camera_to_sample, settings=settings or SPOT_SETTINGS
            )
            if det.count == 1:
                seen[k] = det.positions[0]
    finally:
        scanner.blank()
    good = np.isfinite(seen).all(axis=1)
    if good.sum() < 3:
        raise ScannerCalibrationError(
            f"drive calibration: the spot was seen at {int(good.sum())} of {len(volts)} points"
        )
    return fit_affine(seen[good], volts[good]), seen


def calibrate(
    camera,
    scanner,
    slide_um,
    *,
    guess: Affine2D,
    drive_span: float,
    drive_count: int = 5,
    margin: float = 0.0,
    power: float = 0.05,
    bead_settings: DetectionSettings | None = None,
) -> Calibration:
    """Both steps; the safe field is ±drive_span V (less `margin`) around 0 V.

    The caller puts the slide in for the first step and takes it out for the second.
    """
    cam_fit = calibrate_camera(camera, slide_um, guess=guess, settings=bead_settings)
    volts = drive_grid(drive_span, drive_count)
    return calibrate_drive_only(camera, scanner, cam_fit, volts, margin=margin, power=power)


def drive_grid(drive_span: float, drive_count: int = 5) -> np.ndarray:
    """The drive points [V], shape (drive_count², 2): a square grid of ±drive_span V."""
    span = positive(drive_span, "drive_span")
    return grid(drive_count, 2 * span / (drive_count - 1))


def calibrate_drive_only(
    camera, scanner, cam_fit: AffineFit, volts, *, margin: float = 0.0, power: float = 0.05
) -> Calibration:
    """Step 2 at the drive points `volts` [V] (N, 2), given step 1's fit; returns the whole
    `Calibration`, its safe field the rectangle of the points seen, less `margin` [V]."""
    drive_fit, seen = calibrate_drive(camera, scanner, cam_fit.transform, volts, power=power)
    good = np.isfinite(seen).all(axis=1)
    lo, hi = volts[good].min(axis=0) + margin, volts[good].max(axis=0) - margin
    # Residual of the drive fit expressed in µm (the fit's own residual is in V).
    back = drive_fit.transform.inverse().apply(volts[good])
    res_um = float(np.sqrt(np.mean(np.sum((back - seen[good]) ** 2, axis=1))))
    return Calibration(
        cam_fit.transform,
        drive_fit.transform,
        tuple(lo),
        tuple(hi),
        camera_residual_um=cam_fit.rms_residual,
        drive_residual_um=res_um,
    )


def field_of_view(camera_to_sample: Affine2D, shape: tuple[int, int]) -> np.ndarray:
    """The image's corners in sample µm, shape (4, 2) (pixel centres at the edges)."""
    h, w = shape
    px = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=np.float64)
    return camera_to_sample.apply(px)


def estimate_drive_scale(
    camera, scanner, camera_to_sample: Affine2D, *, step: float = 0.5, power: float = 0.05
) -> tuple[np.ndarray, float]:
    """A coarse look before the drive grid: (spot µm at 0 V (2,), µm per V).

    Parks the beam at (0, 0), (step, 0) and (0, step) V. The laser is blanked afterwards.
    """
    fit_pts = np.array([[0.0, 0.0], [step, 0.0], [0.0, step]])
    _, seen = calibrate_drive(camera, scanner, camera_to_sample, fit_pts, power=power)
    if not np.isfinite(seen).all():
        raise ScannerCalibrationError("drive calibration: the spot is not in view near 0 V")
    scale = 0.5 * (np.linalg.norm(seen[1] - seen[0]) + np.linalg.norm(seen[2] - seen[0])) / step
    return seen[0], float(scale)


def calibrate_sim(
    microscope,
    *,
    slide_count: int = 7,
    slide_spacing: float | None = None,
    drive_span: float | None = None,
    drive_count: int = 5,
    guess: Affine2D | None = None,
    fill: float = 0.75,
) -> Calibration:
    """Calibrate a `SimMicroscope` end to end, as one would the real rig.

    A slide of `slide_count`² beads replaces the sample for step 1; an empty sample for
    step 2; the real sample comes back afterwards. The guess is the nominal pixel size
    about the image centre (the true maps are not used). Unless given, the slide spacing
    and the drive span are chosen so that slide and drive grid cover `fill` of the field
    of view (the drive scale from a coarse three-point look).
    """
    cam = microscope.camera
    started = cam.running
    cam.start()
    try:
        s = microscope.camera_settings
        h, w = s.shape
        ps = s.pixel_size
        if guess is None:
            guess = Affine2D(((ps, 0.0, -ps * w / 2), (0.0, ps, -ps * h / 2)))
        half_view = 0.5 * ps * (min(h, w) - 1)
        if slide_spacing is None:
            slide_spacing = 2 * fill * half_view / (slide_count - 1)
        slide = grid(slide_count, slide_spacing)
        with microscope.swapped_sample(slide):
            cam_fit = calibrate_camera(cam, slide, guess=guess)
        with microscope.swapped_sample(np.empty((0, 2))):
            if drive_span is None:
                centre, um_per_v = estimate_drive_scale(cam, microscope.scanner, cam_fit.transform)
                room = fill * half_view - float(np.abs(centre).max())
                if room <= 0:
                    raise ScannerCalibrationError(
                        "drive calibration: 0 V is at the edge of the view"
                    )
                drive_span = room / um_per_v
            volts = drive_grid(drive_span, drive_count)
            return calibrate_drive_only(cam, microscope.scanner, cam_fit, volts)
    finally:
        if not started:
            cam.stop()
