"""The hardware's range and choice checks go through tvflow.core's validator: each error
is a `HardwareValueError` that names the field, its allowed range (with its unit) and the
bad value, in the validator's one wording."""

from __future__ import annotations

import re

import numpy as np
import pytest
from tvflow.hardware import (
    Affine2D,
    BridgeServer,
    Calibration,
    DetectionSettings,
    HardwareValueError,
    ProtocolError,
    SafeField,
    ScanProgram,
    SimCameraSettings,
    SimMicroscope,
    compile_waveform,
    hardware_config,
)
from tvflow.hardware._protocol import parse_client_message
from tvflow.hardware._waveform import DEFAULT_SAMPLE_RATE

BEADS = np.array([[0.0, 0.0], [20.0, 0.0]])


def _raises(match: str):
    return pytest.raises(HardwareValueError, match="^" + re.escape(match) + "$")


def test_an_integer_with_an_upper_bound_names_its_range():
    # the bridge's port: checked before anything listens
    with _raises("port must be an integer in [0, 65535], got 70000"):
        BridgeServer(None, port=70000)  # type: ignore[arg-type]


def test_a_number_with_a_lower_bound_names_its_unit():
    with _raises("owner_grace must be >= 0 s, got -1"):
        BridgeServer(None, owner_grace=-1)  # type: ignore[arg-type]
    with _raises("radius_sd must be >= 0 µm, got -0.1"):
        SimMicroscope(BEADS, radius_sd=-0.1, arch="cpu")
    with _raises("diffusion must be >= 0 µm²/s, got -1"):
        SimMicroscope(BEADS, diffusion=-1, arch="cpu")
    with _raises("read_noise must be >= 0, got -1.5"):
        SimCameraSettings(read_noise=-1.5)


def test_a_number_with_an_open_lower_bound():
    with _raises("background_factor must be > 1, got 1.0"):
        DetectionSettings(background_factor=1.0)


def test_a_number_in_a_half_open_range():
    # the camera's exposure: above 0 s and at most the driver's longest
    with _raises("exposure must be in (0, 10] s, got 20"):
        SimMicroscope(BEADS, exposure=20, arch="cpu")
    with _raises("exposure must be in (0, 10] s, got 0"):
        SimMicroscope(BEADS, exposure=0, arch="cpu")


def test_a_count_bounded_by_another_value_names_both():
    program = ScanProgram((0.0, 0.0), 0.0, duration=0.01)
    cal = Calibration(Affine2D.similarity(0.162), Affine2D.similarity(0.1), (-9, -9), (9, 9))
    p = round(DEFAULT_SAMPLE_RATE / program.scan_frequency)  # samples per scan
    bad = p // 4 + 1
    with _raises(
        f"flyback_samples (P = {p} samples per scan, at most P/4) must be an integer in "
        f"[1, {p // 4}], got {bad}"
    ):
        compile_waveform(program, cal, flyback_samples=bad)


def test_a_choice_names_the_choices_and_the_closest():
    with _raises(
        "prefilter must be one of 'matched', 'none', got 'matchd' (did you mean 'matched'?)"
    ):
        DetectionSettings(prefilter="matchd")
    with _raises("hardware.clock must be one of 'real', 'virtual', got 'wall'"):
        hardware_config({"clock": "wall"})


def test_a_pair_of_counts_names_the_bad_element():
    with _raises("hardware.sim.shape[1] must be an integer >= 8, got 4"):
        hardware_config({"sim": {"shape": [16, 4]}})
    with _raises("hardware.sim.shape must be [height, width] in px, got [16]"):
        hardware_config({"sim": {"shape": [16]}})


# -- the bridge's wire messages: the same validator, raising ProtocolError ---------------
def _positions_message(**fields) -> dict:
    return {"type": "positions", "frame": 1, "positions": [[0.0, 0.0]], **fields}


def test_a_wire_coordinate_names_its_place_range_and_value():
    with pytest.raises(ProtocolError, match=r"^positions\[0\]\[1\] must be in \[-5000, 5000\] µm"):
        parse_client_message(_positions_message(positions=[[0.0, -6000.0]]))
    with pytest.raises(ProtocolError, match=r"^positions\[0\]\[0\] must be a number, got True"):
        parse_client_message(_positions_message(positions=[[True, 0.0]]))
    with pytest.raises(ProtocolError, match=r"^time must be finite, got inf$"):
        parse_client_message(_positions_message(time=float("inf")))
    # an integer past any float is refused like infinity (no OverflowError)
    with pytest.raises(ProtocolError, match=r"^time must be finite, got "):
        parse_client_message(_positions_message(time=10**400))


def test_a_wire_frame_counter_fits_64_bits():
    top = 2**63 - 1
    assert parse_client_message(_positions_message(frame=top)).frame == top
    with _raises_protocol(f"frame must be an integer in [{-(2**63)}, {top}], got {top + 1}"):
        parse_client_message(_positions_message(frame=top + 1))
    with _raises_protocol("frame must be an integer, got 1.5"):
        parse_client_message(_positions_message(frame=1.5))


def test_a_safe_field_edge_lies_within_the_coordinate_limit():
    with _raises("safe_field.xmax must be in [-5000, 5000] µm, got 6000.0"):
        SafeField.of([-10.0, -10.0, 6000.0, 10.0])


def _raises_protocol(match: str):
    return pytest.raises(ProtocolError, match="^" + re.escape(match) + "$")
