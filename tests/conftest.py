"""Shared fixtures: one Taichi runtime per test process, on the CPU unless CUDA is asked."""

from __future__ import annotations

import pytest

from tvflow.kernels import FlowParams

PAPER = FlowParams()
# A second, deliberately different set, so that no constant can hide in the kernels.
OTHER = FlowParams(
    heat_spot_radius=3.0,
    peak_temperature_rise=6.0,
    thermal_expansion=3e-4,
    thermal_viscosity=0.05,
    scan_length=20.0,
    scan_frequency=1500.0,
    velocity_factor=2.5,
    amplitude="constant",
)


@pytest.fixture(scope="session")
def paper_params() -> FlowParams:
    return PAPER


def cuda_or_skip() -> None:
    from tvflow.kernels import cuda_available

    if not cuda_available():
        pytest.skip("no CUDA device on this machine (libcuda not found)")
