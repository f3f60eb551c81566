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


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Step maps built by tests go to a fresh folder, never the user's cache."""
    import os

    folder = tmp_path_factory.mktemp("tvflow-cache")
    old = os.environ.get("TVFLOW_CACHE_DIR")
    os.environ["TVFLOW_CACHE_DIR"] = str(folder)
    yield folder
    if old is None:
        os.environ.pop("TVFLOW_CACHE_DIR", None)
    else:
        os.environ["TVFLOW_CACHE_DIR"] = old
