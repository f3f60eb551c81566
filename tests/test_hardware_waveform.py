"""ScanProgram validation and the waveform compiler, sample by sample."""

from __future__ import annotations

import math

import numpy as np
import pytest
from tvflow.hardware import Affine2D, Calibration, HardwareValueError, ScanProgram, compile_waveform
from tvflow.hardware._waveform import DEFAULT_SAMPLE_RATE
from tvflow.kernels import FlowParams

# A deliberately skewed, rotated, offset drive map, so no identity can hide a bug.
DRIVE = Affine2D(((0.11, -0.012, 0.3), (0.009, 0.095, -0.2)))
CAL = Calibration(Affine2D.similarity(0.162), DRIVE, (-9.0, -9.0), (9.0, 9.0))


def test_program_fields_and_validation():
    p = ScanProgram((1, 2), 0.5)
    assert p.centre == (1.0, 2.0) and p.length == 15.54 and p.scan_frequency == 2000.0
    assert p.amplitude == "cos2" and p.power == 1.0
    assert p.scan_count == round(2000 * 1.67)
    np.testing.assert_allclose(
        p.endpoints,
        [
            [1 - 7.77 * math.cos(0.5), 2 - 7.77 * math.sin(0.5)],
            [1 + 7.77 * math.cos(0.5), 2 + 7.77 * math.sin(0.5)],
        ],
    )
    np.testing.assert_allclose(p.path, [1, 2, 0.5])
    with pytest.raises(AttributeError):
        p.angle = 1.0  # frozen
    for kwargs, field in [
        ({"centre": (0, math.nan)}, "centre"),
        ({"centre": (1, 2, 3)}, "centre"),
        ({"angle": math.inf}, "angle"),
        ({"length": 0}, "length"),
        ({"scan_frequency": -1}, "scan_frequency"),
        ({"duration": 0}, "duration"),
        ({"duration": 1e-5}, "holds no scan"),
        ({"amplitude": "square"}, "amplitude"),
        ({"power": 1.5}, "power"),
        ({"power": True}, "power"),
    ]:
        args = {"centre": (0, 0), "angle": 0.0, **kwargs}
        with pytest.raises(HardwareValueError, match=field):
            ScanProgram(**args)


def test_program_from_kernel_path_and_params():
    fp = FlowParams(scan_length=12.0, scan_frequency=1500.0, amplitude="constant")
    p = ScanProgram.from_path([3.0, -4.0, 1.25], duration=0.2, params=fp, power=0.5)
    assert (p.centre, p.angle, p.length, p.scan_frequency) == ((3.0, -4.0), 1.25, 12.0, 1500.0)
    assert p.amplitude == "constant" and p.power == 0.5 and p.scan_count == 300


def _expected_tau(P: int, F: int, length: float) -> np.ndarray:
    S = P - F
    l = length / 2
    return np.array([l * (2 * (k + 0.5) / S - 1) if k < S else -l for k in range(P)])


@pytest.mark.parametrize("amplitude", ["cos2", "constant"])
def test_waveform_sample_by_sample(amplitude):
    prog = ScanProgram((4.0, -3.0), 0.7, duration=0.01, amplitude=amplitude, power=0.6)
    wf = compile_waveform(prog, CAL, amplitude_full_scale=2.0)
    P = int(DEFAULT_SAMPLE_RATE / 2000)
    assert wf.samples.shape == (3, P) and P == 250
    assert wf.sample_rate == DEFAULT_SAMPLE_RATE and wf.scan_frequency == 2000.0
    assert wf.scan_count == 20 and wf.duration == pytest.approx(0.01)
    assert wf.flyback_samples == 2 and wf.clamped_samples == 0
    tau = _expected_tau(P, 2, prog.length)
    u = np.array([math.cos(0.7), math.sin(0.7)])
    for k in range(P):  # every sample, independently of the compiler's vector code
        um = np.array(prog.centre) + tau[k] * u
        vx = 0.11 * um[0] - 0.012 * um[1] + 0.3
        vy = 0.009 * um[0] + 0.095 * um[1] - 0.2
        if k < P - 2:
            a = 1.0 if amplitude == "constant" else math.cos(math.pi * tau[k] / prog.length) ** 2
            amp = 0.6 * 2.0 * a
        else:
            amp = 0.0  # fly-back: blanked, beam back at the start
        assert wf.x[k] == pytest.approx(vx, abs=1e-12)
        assert wf.y[k] == pytest.approx(vy, abs=1e-12)
        assert wf.amplitude[k] == pytest.approx(amp, abs=1e-12)
    # The sweep is linear in time, symmetric about the centre, and runs along +u.
    assert np.all(np.diff(wf.x[: P - 2]) * np.sign(np.diff(wf.x[: P - 2]).mean()) > 0)
    np.testing.assert_allclose(
        wf.samples[:2, : P - 2].mean(axis=1), CAL.to_drive(np.array(prog.centre)), atol=1e-12
    )
    if amplitude == "cos2":
        # Zero at both ends of the path, peak at its middle.
        assert wf.amplitude[0] < 1e-3 and wf.amplitude[P - 3] < 1e-3
        assert wf.amplitude.max() == pytest.approx(1.2, rel=1e-4)
        # <A²> over a sweep approximates the continuous ∫A² dτ / 2l = 3/8.
        a = wf.amplitude[: P - 2] / 1.2
        assert np.mean(a**2) == pytest.approx(3 / 8, rel=1e-9)


def test_waveform_is_read_only_and_tiles_whole_periods():
    wf = compile_waveform(ScanProgram((0, 0), 0.0, duration=0.01), CAL)
    assert not wf.samples.flags.writeable
    t = wf.tiled(3)
    assert t.shape == (3, 3 * wf.samples_per_scan)
    np.testing.assert_array_equal(t[:, wf.samples_per_scan : 2 * wf.samples_per_scan], wf.samples)


def test_waveform_clamps_to_the_safe_field():
    tight = Calibration(CAL.camera_to_sample, DRIVE, (-0.5, -0.5), (0.5, 0.5))
    prog = ScanProgram((0, 0), 0.0, duration=0.01)  # sweep ±7.77 µm -> beyond ±0.5 V in x
    wf = compile_waveform(prog, tight)
    assert wf.clamped_samples > 0
    assert wf.x.min() >= -0.5 and wf.x.max() <= 0.5
    assert wf.y.min() >= -0.5 and wf.y.max() <= 0.5
    assert wf.amplitude.min() >= 0.0 and wf.amplitude.max() <= 1.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sample_rate": 333_333.0}, "integer"),
        ({"sample_rate": 4000.0}, ">= 4"),
        ({"flyback_samples": 0}, "flyback_samples"),
        ({"flyback_samples": 100}, "P/4"),
        ({"amplitude_full_scale": 0}, "amplitude_full_scale"),
    ],
)
def test_waveform_refuses_bad_settings(kwargs, match):
    with pytest.raises(HardwareValueError, match=match):
        compile_waveform(ScanProgram((0, 0), 0.0, duration=0.01), CAL, **kwargs)


def test_waveform_other_rates_and_frequencies():
    prog = ScanProgram((0, 0), 0.0, scan_frequency=1500.0, duration=0.02)
    wf = compile_waveform(prog, CAL, sample_rate=300_000.0, flyback_samples=1)
    assert wf.samples_per_scan == 200 and wf.scan_count == 30
    assert wf.amplitude[-1] == 0.0 and 0.0 < wf.amplitude[-2] < 1e-3  # cos² end, then blank
